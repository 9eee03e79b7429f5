"""Writes tests/compat/data/spconv_2.3.8_indice_keys.json: the indice_key sets of spconv 2.3.8
(tests/compat/spconv_key_cases.py). Run with a Python that has spconv 2.3.8, from the repository
root: ``/tmp/spv/bin/python -m tests.compat.make_spconv_key_fixtures``."""

from __future__ import annotations

import json
from pathlib import Path

from tests.compat.spconv_key_cases import NETWORKS, layer_keys, network_keys

OUT = Path(__file__).resolve().parent / "data" / "spconv_2.3.8_indice_keys.json"


def main() -> None:
    import spconv.pytorch as L

    out = {"networks": {name: network_keys(L, name) for name in NETWORKS}, "layers": layer_keys(L)}
    OUT.write_text(json.dumps(out, indent=0))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
