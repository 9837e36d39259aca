"""``nerfhub render``: reference renders of a representation (or of a stored variant), one
PNG per dataset view, optionally scored (``offline/render/views.py``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from nerfhub.cli.options import bits, positive_int
from nerfhub.errors import InputError


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``render``."""
    render = sub.add_parser(
        "render",
        help="reference renders of a representation, one PNG per dataset view",
        description=(
            "Render a representation folder exactly as the browser viewer will (deferred, "
            "nearest texels, binary alpha, 2x supersampled coverage, white background), one "
            "PNG per view, named after the dataset's image files so they can be scored "
            "against ground truth."
        ),
    )
    render.add_argument(
        "--rep",
        type=Path,
        default=None,
        metavar="DIR",
        help="a representation folder (or use --store/--name/--variant)",
    )
    render.add_argument(
        "--store",
        type=Path,
        default=None,
        metavar="STORE",
        help="render a stored variant, decoded from the store's blobs",
    )
    render.add_argument("--name", default=None, metavar="NAME", help="scene name in --store")
    render.add_argument(
        "--variant",
        default="best",
        metavar="ID|baseline|best",
        help="which stored variant (default: best quality)",
    )
    render.add_argument("--out", type=Path, required=True, metavar="DIR")
    render.add_argument(
        "--data",
        type=Path,
        default=None,
        metavar="DATA_DIR",
        help="take cameras from this dataset (default: those stored in the representation)",
    )
    render.add_argument("--split", default="test", help="which split's views (default: test)")
    render.add_argument("--every", type=positive_int, default=1, help="every K-th view")
    render.add_argument(
        "--width", type=positive_int, default=None, help="MLP width (default: widest)"
    )
    render.add_argument("--bits", type=bits, default=8, help="feature bit depth 1..8 (default 8)")
    render.add_argument(
        "--score",
        action="store_true",
        help="with --data: also print PSNR/SSIM against the dataset's images (scores.json)",
    )
    render.add_argument(
        "--native",
        action="store_true",
        help="with --data: render and score at the dataset's own resolution (default: at the "
        "resolution the representation was trained at, the dataset's images downscaled to it)",
    )
    render.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Load ``--rep`` (or decode ``--store``'s variant, ``offline/publish/stored.py``) and
    ``render_views`` it."""
    from nerfhub.offline.runtime.jax_cache import configure

    configure()
    from nerfhub.cli.progress import Bars
    from nerfhub.offline.render.views import render_views
    from nerfhub.offline.scene.representation import Representation

    if args.score and args.data is None:
        raise InputError("--score needs --data DATA_DIR (the ground-truth images)")
    if args.native and args.data is None:
        raise InputError("--native needs --data DATA_DIR (whose resolution to render at)")
    depth: int = args.bits
    if args.rep is not None:
        if args.store is not None:
            raise InputError("give either --rep DIR or --store STORE --name NAME, not both")
        rep = Representation.load(args.rep)
        source = str(args.rep)
    else:
        from nerfhub.offline.publish.stored import load_variant

        if args.store is None or args.name is None:
            raise InputError("give --rep DIR, or --store STORE --name NAME [--variant ID]")
        rep, record = load_variant(args.store, args.name, args.variant)
        source = f"{args.store}:{args.name}:{record['id']}"
        if depth == 8:  # a stored variant is already at its bit depth
            depth = int(record["knobs"]["bd"])
    with Bars() as bars:
        done = render_views(
            rep,
            args.out,
            source=source,
            label=str(args.rep),
            split=args.split,
            every=args.every,
            width=args.width,
            bits=depth,
            data=args.data,
            score=args.score,
            native=args.native,
            progress=bars.counter("rendering", "view"),
        )
    print(
        f"rendered {done.views} {done.split} views at width {done.width}, {done.bits} bits "
        f"into {args.out} in {done.seconds:.1f} s"
    )
    if done.scores is not None:
        print(
            f"PSNR {done.scores.mean_psnr:.2f} dB, SSIM {done.scores.mean_ssim:.4f} "
            f"(mean over {done.views} views; per view in scores.json)"
        )
    return 0
