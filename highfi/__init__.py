"""High-fidelity pipeline: road profile -> vehicle and tyre -> layered-soil FE -> indicators.

SI units throughout the library; CLI and app convert at their edges.

    from highfi import Scenario, Hump, run      # run(scenario, method="green" | "direct")
"""

__version__ = "0.5.0"

from highfi.road import Hump  # noqa: E402
from highfi.scenario import Result, Scenario  # noqa: E402


def run(scenario, method: str = "green", **kwargs):
    """The full solver (``highfi.pipeline.run``); imported on first use."""
    from highfi.pipeline import run as _run

    return _run(scenario, method, **kwargs)


__all__ = ["Hump", "Result", "Scenario", "run", "__version__"]
