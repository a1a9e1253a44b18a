"""The app's caches (streamlit ``cache_resource`` / ``cache_data``), and the warm-up that
fills them for the default page while the server starts.

The cached functions live here, not in ``app.py``: streamlit runs the page script as a
fresh ``__main__`` module in every session, and keys its caches by the function's module.
Functions of an imported module are the same objects in every session and in the
warm-up thread, so what the warm-up computed is what the first session finds.

``streamlit run app.py`` serves the page through ``st.App`` (the end of ``app.py``), whose
lifespan starts :func:`warm_up` in a background thread: the server answers at once,
and torch's import, the model's load and the default estimate (about 2-3 s on a 2-core
machine) are done by the time a planner's browser asks for them, or are waited for
where they stand.
"""

from __future__ import annotations

import json
import time

import streamlit as st
from streamlit.logger import get_logger

from highfi.pipeline import data_dir
from planner import core

LOG = get_logger(__name__)


@st.cache_resource(show_spinner=False, max_entries=8)
def load_surrogate(model_dir: str, stamp: tuple):
    """The surrogate checkpoint in ``model_dir`` (reloaded when its files change)."""
    from pathlib import Path

    import torch

    from surrogate import load_model

    # One thread: the ensemble's matrices are tiny, and on a shared 2-core machine torch's
    # default thread pool makes a forward pass ~10 ms instead of ~0.3 ms.
    torch.set_num_threads(1)
    return load_model(Path(model_dir))


@st.cache_resource(show_spinner=False, max_entries=4)
def load_green(soil: str, stamp: tuple):
    """The soil's Green's function (reloaded when the file changes)."""
    from highfi.pipeline import get_green

    return get_green(soil)


@st.cache_data(show_spinner=False, max_entries=1024)
def surrogate_result(key: str, model_dir: str, stamp: tuple, max_uncertainty: float,
                     accuracy_gate: bool):
    scenario = core.Scenario.from_dict(json.loads(key))
    t0 = time.perf_counter()
    est = core.surrogate_estimate(load_surrogate(model_dir, stamp), scenario, max_uncertainty,
                                  accuracy_gate)
    est.seconds = time.perf_counter() - t0
    return est


@st.cache_data(show_spinner=False, max_entries=64)
def full_solver_result(key: str, stamp: tuple):
    scenario = core.Scenario.from_dict(json.loads(key))
    t0 = time.perf_counter()
    gf = load_green(scenario.soil, stamp)
    est = core.full_solver_estimate(scenario, gf.distances_m)
    est.seconds = time.perf_counter() - t0
    return est


@st.cache_data(show_spinner=False, max_entries=64)
def sweep_result(key: str, model_dir: str, stamp: tuple, max_uncertainty: float,
                 accuracy_gate: bool) -> core.SpeedSweep:
    """The scenario ``key`` (its speed aside) at every speed of the surrogate's domain."""
    model = load_surrogate(model_dir, stamp)
    return core.speed_sweep(model, core.Scenario.from_dict(json.loads(key)),
                            core.sweep_speeds_kmh(model.bounds), max_uncertainty,
                            accuracy_gate)


def model_stamp(info: core.SoilInfo) -> tuple:
    """The cache stamp of a soil's registered model (its files' paths, times and sizes)."""
    return core.file_stamp(*sorted(info.model_dir.glob("*")))


def default_max_uncertainty() -> float:
    """The page's default threshold, computed as the page computes it from its field (%)."""
    return (100 * core.DEFAULT_MAX_UNCERTAINTY) / 100


def warm_up(root=None) -> dict:
    """Compute what the default page asks for first: the default soil's surrogate, its
    estimate of the default scenario and that hump's speed sweep (gate on, the default
    threshold). Returns what was done and how long it took; never raises (a problem is
    the page's to report, with its own messages, when a planner asks)."""
    t0 = time.perf_counter()
    out: dict = {"soil": None, "seconds": None, "error": None}
    try:
        soils = core.list_soils(data_dir() if root is None else root)
        info = {s.id: s for s in soils}.get(core.default_soil([s.id for s in soils]))
        if info is None or not info.has_model:
            return out
        out["soil"] = info.id
        scenario = core.build_scenario({**core.DEFAULT_INPUTS, "soil": info.id})
        key = core.scenario_key(scenario)
        args = (key, str(info.model_dir), model_stamp(info), default_max_uncertainty(), True)
        surrogate_result(*args)
        sweep_result(*args)
        import pandas  # noqa: F401 - the page's tables: 0.4 s more of the first session
    except Exception as exc:  # noqa: BLE001 - the page reports problems itself
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        out["seconds"] = time.perf_counter() - t0
    return out


def warm_up_logged() -> None:
    """:func:`warm_up`, its outcome in the server's log."""
    res = warm_up()
    if res["error"]:
        LOG.warning("warm-up of the default page failed after %.1f s (%s); the page will "
                    "try again when asked", res["seconds"], res["error"])
    elif res["soil"]:
        LOG.info("default page of soil %s ready in %.1f s", res["soil"], res["seconds"])
