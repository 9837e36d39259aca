"""What ``nerfhub build`` / ``profile`` / ``demo`` print at the end (offline/publish/build.py
``format_summary``); the build itself is tests/cli/commands/test_build.py's."""

from __future__ import annotations

from typing import Any

from nerfhub.offline.publish.build import STAGES, format_summary


def _report(smallest: dict[str, Any] | None) -> dict[str, Any]:
    width = {
        "exact_hypervolume": None,
        "hypervolume_ratio": None,
        "variants": 7,
        "evaluations": 120,
        "generations": 4,
        "seconds": 12.4,
        "smallest_at_baseline_quality": None
        if smallest is None
        else {"size_bytes": smallest["size_bytes"], "reduction": smallest["reduction"]},
    }
    return {
        "baseline": {"size_bytes": 2_000_000, "psnr_db": 24.5},
        "widths": {"16": width},
        "smallest_at_baseline_quality": smallest,
        "catalog": {"name": "lego", "generation": 3, "sha256": "ab" * 32},
        "plots": {"fronts": "f.png", "indicators": "i.png"},
    }


def test_the_summary_names_the_baseline_each_width_and_the_catalog() -> None:
    smallest = {"variant": "w16-x", "size_bytes": 1_500_000, "reduction": 0.25}
    assert format_summary(_report(smallest)).splitlines() == [
        "baseline: 2.000 MB, 24.50 dB vs reference",
        "width 16: 7 variants, 120 evaluated in 4 generations, 12 s; smallest at baseline "
        "quality 1.500 MB (-25.0 %)",
        "smallest at baseline quality: w16-x 1.500 MB (25.0 % smaller than the baseline)",
        f"catalog lego generation 3 ({'ab' * 6})",
        "plots: f.png, i.png",
    ]


def test_a_width_without_a_variant_at_baseline_quality_says_so() -> None:
    lines = format_summary(_report(None)).splitlines()
    assert lines[1].endswith("; none at baseline quality")
    assert not any(line.startswith("smallest") for line in lines)
    assert STAGES == ("train", "profile")
