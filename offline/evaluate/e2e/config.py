"""What one ``nerfhub bench e2e`` run measures: the networks, the contexts, the browser and
the run's settings (``E2EConfig``), all frozen; checked before the first load.

Networks (bandwidth, RTT): 550 Mbps/10 ms and 220 Mbps/20 ms (paper §5, Fig. 19), 50 Mbps/
40 ms and 10 Mbps/80 ms (home broadband and a slow mobile link), and ``paper-equivalent``:
the bandwidth at which the scene's baseline bytes take 1.1 s (the paper's baseline load),
RTT 10 ms. Contexts: the paper's default (0 dB, 30 fps) on every network; the fps targets
15/30/45/60 (Fig. 17) and tolerances 0/0.5/1/2 dB (Fig. 18) on the headline network.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from nerfhub.errors import InputError

CHROMIUM = Path("/usr/bin/chromium")
#: headless WebGL2 with float render targets through SwiftShader (docs/facts.md, browsers)
CHROMIUM_ARGS: tuple[str, ...] = (
    "--headless",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


class NetworkConditions(NamedTuple):
    """A throttled link; a JSON list ``[mbps, rtt_ms]`` in the report."""

    mbps: float
    rtt_ms: float


#: name → conditions; ``paper-equivalent`` is computed per scene (``paper_equivalent``)
NETWORKS: dict[str, NetworkConditions] = {
    "550": NetworkConditions(550.0, 10.0),
    "220": NetworkConditions(220.0, 20.0),
    "50": NetworkConditions(50.0, 40.0),
    "10": NetworkConditions(10.0, 80.0),
}
PAPER_EQUIVALENT = "paper-equivalent"
#: the paper's baseline load time at 550 Mbps (paper §5.1)
PAPER_BASELINE_S = 1.1
PAPER_EQUIVALENT_RTT_MS = 10.0
#: bandwidths within this ratio of each other are "as fast" in the Fig. 19 trend check
SAME_BANDWIDTH = 1.1
#: the fps window: the viewer's ``nerfhub:fps`` events over this long after the first frame
FPS_WINDOW_MS = 5000.0
LOAD_TIMEOUT_MS = 180_000
#: how often (ms) the harness asks a page whether its first frame is in. Not Playwright's
#: default (``"raf"``, every animation frame), which keeps a software GPU's compositor
#: drawing for the whole load, CPU taken from the decoder being timed (``client/dev/
#: trace_load.py`` shows it; docs/results/e2e.md). The viewer stamps its own first-frame
#: time, so the interval only delays when the harness reads it.
POLL_MS = 50
#: The viewer's ``settle=`` (ms after the navigation began): its first request waits until
#: the page's own start-up is over (module and Draco decoder compiles, the new tab's initial
#: document torn down), so that the latency runs from "the time when a user requests a
#: scene" (paper §1) in a viewer that is up. ``benchmarks/bench_settle.py`` measures the
#: effect (docs/results/e2e.md).
SETTLE_MS = 1300
#: the server's LUT reports per client and minute (docs/serving.md)
LUT_REPORTS_PER_MINUTE = 6
#: the default networks of a full run and of ``--quick``
FULL_NETWORKS = "550,220,50,10,paper"
QUICK_NETWORKS = "550"


def network_arg(text: str) -> NetworkConditions:
    """An argparse type for a network: a name of ``NETWORKS`` or ``MBPS/RTT_MS``, e.g.
    ``10.05/10`` (the dev tools and benchmarks that load the viewer)."""
    if text in NETWORKS:
        return NETWORKS[text]
    try:
        mbps, rtt = (float(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: a network is one of {', '.join(sorted(NETWORKS))} or MBPS/RTT_MS"
        ) from None
    if not (mbps > 0 and rtt >= 0):
        raise argparse.ArgumentTypeError(f"{text!r}: bandwidth must be > 0 and RTT >= 0")
    return NetworkConditions(mbps, rtt)


def network_names(spec: str) -> tuple[str, ...]:
    """``--networks``: comma-separated names of ``NETWORKS`` and ``paper``."""
    names = [n.strip() for n in spec.split(",") if n.strip()]
    for n in names:
        if n not in NETWORKS and n not in ("paper", PAPER_EQUIVALENT):
            raise InputError(f"--networks: unknown {n!r} (known: 550, 220, 50, 10, paper)")
    return tuple(PAPER_EQUIVALENT if n == "paper" else n for n in names)


def paper_equivalent(baseline_bytes: int) -> NetworkConditions:
    """The link on which ``baseline_bytes`` take the paper's 1.1 s (paper §5.1)."""
    return NetworkConditions(baseline_bytes * 8.0 / PAPER_BASELINE_S / 1e6, PAPER_EQUIVALENT_RTT_MS)


@dataclass(frozen=True)
class ContextPreset:
    """A named client context (paper §3.3: quality tolerance, fps target) the harness
    negotiates under; ``groups`` are the figures its points belong to."""

    name: str
    qtol: float
    fps: float
    groups: tuple[str, ...]


#: the context groups whose points report a measured class's fps: the headline's default
#: (Fig. 15) and the fps sweep (Fig. 17)
FPS_GROUPS = ("default", "fps")


def contexts(quick: bool) -> list[ContextPreset]:
    """The paper's default, the fps sweep (Fig. 17) and the tolerance sweep (Fig. 18)."""
    out = [ContextPreset("default", 0.0, 30.0, ("default", "fps", "tol"))]
    if quick:
        return [*out, ContextPreset("tol-2", 2.0, 30.0, ("tol",))]
    out += [ContextPreset(f"fps-{f}", 0.0, float(f), ("fps",)) for f in (15, 45, 60)]
    out += [ContextPreset(f"tol-{t:g}", t, 30.0, ("tol",)) for t in (0.5, 1.0, 2.0)]
    return out


def scene_pairs(stores: Sequence[Path], scenes: Sequence[str]) -> tuple[tuple[Path, str], ...]:
    """(store, scene) pairs from repeated ``--store``/``--scene``: one store for every scene,
    or one store per scene; each scene must be published there."""
    if not stores:
        raise InputError("give --store STORE (and --scene NAME) for each scene")
    if len(stores) == 1:
        if not scenes:
            raise InputError("give --scene NAME")
        pairs = [(stores[0], s) for s in scenes]
    elif len(stores) != len(scenes):
        raise InputError(f"{len(stores)} --store but {len(scenes)} --scene: pair them up")
    else:
        pairs = list(zip(stores, scenes, strict=True))
    for store, name in pairs:  # before the first scene's minutes of loads, not after
        if not (Path(store) / "catalogs" / f"{name}.json").is_file():
            raise InputError(
                f"{store} has no published scene {name!r} (no catalogs/{name}.json): build it "
                f"first (nerfhub build DATA --store {store} --name {name})"
            )
    return tuple(pairs)


@dataclass(frozen=True)
class E2EConfig:
    """One run: where it writes, what it loads, and how the origin and browser start.

    ``devices`` are LUT files of simulated classes (``None``: the packaged ones,
    ``devices.packaged_device_files``). ``serve_args`` go to every ``nerfhub serve`` the run
    starts (e.g. ``("--client-dir", DIR)`` to measure another viewer); ``chromium_args``
    to the browser. ``command`` is the command line the report names."""

    out: Path
    scenes: tuple[tuple[Path, str], ...]
    quick: bool = False
    reps: int = 5
    networks: tuple[str, ...] = ()
    devices: tuple[Path, ...] | None = None
    serve_args: tuple[str, ...] = ()
    chromium: Path = CHROMIUM
    chromium_args: tuple[str, ...] = CHROMIUM_ARGS
    command: str = "nerfhub bench e2e"
    #: folders a relative dataset path of a catalog's provenance is also looked up under
    #: (besides the working directory: it is relative to where the build ran)
    dataset_roots: tuple[Path, ...] = ()

    @classmethod
    def from_options(
        cls,
        *,
        out: Path,
        stores: Sequence[Path],
        scenes: Sequence[str],
        quick: bool = False,
        reps: int = 5,
        networks: str | None = None,
        devices: Sequence[Path] | None = None,
        serve_args: Sequence[str] = (),
        chromium_args: Sequence[str] = CHROMIUM_ARGS,
        command: str = "nerfhub bench e2e",
    ) -> E2EConfig:
        """The command line's settings, checked: ``--quick`` is one repetition on one
        network (550 unless ``networks``); a full run's default is every network."""
        pairs = scene_pairs(stores, scenes)
        nets = network_names(networks or (QUICK_NETWORKS if quick else FULL_NETWORKS))
        return cls(
            out=out,
            scenes=pairs,
            quick=quick,
            reps=1 if quick else reps,
            networks=nets,
            devices=None if devices is None else tuple(devices),
            serve_args=tuple(serve_args),
            chromium_args=tuple(chromium_args),
            command=command,
        )
