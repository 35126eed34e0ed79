"""docs/design.md's QoS table says what the nodes do: read from their sources and the profiles.

Every `create_publisher` and `create_subscription` of the node modules whose topic is a name of
`tdrive_control.interfaces` (the recorder's topics come from its parameters and adapt their QoS, so
it has none) is resolved to its profile in `tdrive_control.nodes.qos`. The table must have a row for
every written topic, with its type, writer, reliability, depth, durability and profile name, and the
"Readers" paragraph must name every reader's profile.
"""
import ast
import re
from pathlib import Path

import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from tdrive_control import interfaces
from tdrive_control.nodes import qos

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / 'docs' / 'design.md'
NODE_MODULES = sorted(path for package in ('tdrive_control', 'tdrive_sim')
                      for path in (ROOT / package / 'nodes').glob('*.py'))
EVERY_NODE = 'diagnostics'
"""The module whose publisher every node has."""

RELIABILITY = {ReliabilityPolicy.RELIABLE: 'reliable', ReliabilityPolicy.BEST_EFFORT: 'best-effort'}
DURABILITY = {DurabilityPolicy.VOLATILE: 'volatile', DurabilityPolicy.TRANSIENT_LOCAL: 'transient-local'}


def profile(name: str) -> QoSProfile:
    """The profile a node passes as `name`: a QoSProfile, or a depth (rclpy's default profile)."""
    value = getattr(qos, name)
    return value if isinstance(value, QoSProfile) else QoSProfile(depth=value)


def endpoints(kind: str) -> set[tuple[str, str, str]]:
    """(node module, topic, profile name) of every `create_<kind>` call with a topic of interfaces."""
    found = set()
    qos_argument = 2 if kind == 'publisher' else 3
    for path in NODE_MODULES:
        for call in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute)
                    and call.func.attr == f'create_{kind}'):
                continue
            topic, profile_name = call.args[1], call.args[qos_argument]
            if isinstance(topic, ast.Name) and hasattr(interfaces, topic.id):
                assert isinstance(profile_name, ast.Name), f'{path.name}:{call.lineno}: QoS not a named profile'
                found.add((path.stem, getattr(interfaces, topic.id), profile_name.id))
    return found


def section(title: str) -> str:
    text = DESIGN.read_text(encoding='utf-8')
    start = text.index(f'\n## {title}\n')
    end = text.find('\n## ', start + 1)
    return text[start:end if end >= 0 else None]


def table_rows() -> dict[str, dict[str, str]]:
    rows = {}
    for line in section('Topics and QoS').splitlines():
        cells = [cell.strip() for cell in line.strip().strip('|').split('|')]
        if len(cells) == 4 and cells[0].startswith('`'):
            rows[cells[0].strip('`')] = dict(zip(('type', 'writer', 'qos'), cells[1:]))
    return rows


def described(qos_text: str) -> dict:
    """Reliability, depth, durability and the profile's name as a QoS cell of the table states them."""
    reliability = re.search(r'\b(reliable|best-effort)\b', qos_text)
    depth = re.search(r'keep-last (\d+)', qos_text)
    durability = re.search(r'\b(volatile|transient-local)\b', qos_text)
    name = re.search(r'`(\w+_QOS)`', qos_text)
    return {'reliability': reliability and reliability[1], 'depth': depth and int(depth[1]),
            'durability': durability and durability[1], 'name': name and name[1]}


def as_described(name: str) -> dict:
    value = profile(name)
    assert value.history == HistoryPolicy.KEEP_LAST
    return {'reliability': RELIABILITY[value.reliability], 'depth': value.depth,
            'durability': DURABILITY[value.durability], 'name': name}


WRITERS = endpoints('publisher')


def test_the_sources_are_read():
    """A wrong parse would find nothing and pass every comparison below."""
    assert {topic for _, topic, _ in WRITERS} >= {interfaces.SENSORS_TOPIC, interfaces.CLOCK_TOPIC,
                                                  interfaces.DIAGNOSTICS_TOPIC, interfaces.THRUST_TOPIC}
    assert (EVERY_NODE, interfaces.DIAGNOSTICS_TOPIC, 'DIAGNOSTICS_QOS') in WRITERS


def test_every_written_topic_has_a_row_and_every_row_a_writer():
    assert set(table_rows()) == {topic for _, topic, _ in WRITERS}


@pytest.mark.parametrize('module, topic, profile_name', sorted(WRITERS),
                         ids=lambda value: str(value))
def test_the_row_states_the_writers_profile(module, topic, profile_name):
    row = table_rows().get(topic)
    assert row is not None, f'{topic} has no row in docs/design.md, "Topics and QoS"'
    assert row['type'] == interfaces.TOPIC_TYPES[topic].replace('/msg/', '/')
    assert row['writer'] == ('every node' if module == EVERY_NODE else module)
    stated = described(row['qos'])
    expected = as_described(profile_name)
    if stated['name'] is None:  # the cell may leave the profile's name out, not its policies
        expected['name'] = None
    assert stated == expected


def test_the_readers_paragraph_names_every_readers_profile():
    paragraph = next(part for part in section('Topics and QoS').split('\n\n') if part.startswith('Readers:'))
    paragraph = re.sub(r'\s+', ' ', paragraph)
    stated = set(re.findall(r'`([\w/]+)` with `(\w+_QOS)`', paragraph))
    read = {(topic, profile_name) for _, topic, profile_name in endpoints('subscription')}
    assert read and stated == read
