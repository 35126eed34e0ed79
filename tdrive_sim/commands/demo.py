"""`tdrive demo`: the model on the default parameters - the Table 1 fit and what it implies."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--json', metavar='FILE', help='also write the figures as JSON to FILE')


def run(args: argparse.Namespace) -> int:
    import json

    from tdrive_sim.model_summary import model_summary, format_model_summary

    summary = model_summary()
    print(format_model_summary(summary))
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(summary, stream, indent=2)
    return 0
