"""The one JSON encoding of every synth output: sorted keys, fixed indent, byte-identical reruns."""

from __future__ import annotations

import json


def json_text(value: object) -> str:
    return json.dumps(value, indent=1, sort_keys=True) + "\n"
