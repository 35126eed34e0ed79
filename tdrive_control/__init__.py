"""tdrive_control: what runs on the device - the paper's model, the regime detector, the controller.

Nothing here imports tdrive_sim; the model and the control laws import no rclpy either (only the
node shells under tdrive_control.nodes do).
"""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version('tdrive')
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = '0+unknown'
