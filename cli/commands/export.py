"""``nerfhub export``: one variant of a representation in MobileNeRF's own viewer layout
(docs/formats.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from nerfhub.cli.options import bits, positive_int


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``export``."""
    export = sub.add_parser(
        "export",
        help="write one variant in MobileNeRF's own viewer layout",
        description=(
            "Write shape0.obj, shape0.pngfeat0.png, shape0.pngfeat1.png and mlp.json for one "
            "(width, bit depth) of a representation, readable by MobileNeRF's viewer."
        ),
    )
    export.add_argument("--rep", type=Path, required=True, metavar="DIR")
    export.add_argument("--out", type=Path, required=True, metavar="DIR")
    export.add_argument("--width", type=positive_int, default=None)
    export.add_argument("--bits", type=bits, default=8)
    export.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """``Representation.export_mobilenerf`` (``offline/scene/representation.py``)."""
    from nerfhub.offline.runtime.jax_cache import configure

    configure()
    from nerfhub.offline.scene.representation import Representation

    rep = Representation.load(args.rep)
    out = rep.export_mobilenerf(args.out, width=args.width, bits=args.bits)
    print(f"wrote MobileNeRF layout to {out}")
    return 0
