"""sindyc-fl: the feedback linearization of a SINDYc model identified from C1's data settles
like the exact law, because C1's terms are in its library (and a wrong model does not)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.evaluation.control_benchmark import BenchmarkConfig, loop_metrics, run_control_benchmark
from flinn.evaluation.control_peers import control_peers
from flinn.evaluation.control_targets import equilibrium_at
from flinn.feedback import AnalyticController
from flinn.generation import simulate_dataset
from flinn.systems import C1

pytest.importorskip("pysindy")

from flinn.evaluation.peers.sindyc_control import fit_control_model, sindyc_fl_controller  # noqa: E402

torch.set_num_threads(1)

#: The loops' period (s): the identified model is continuous, so coarser than the data's.
DT = 0.01
DESIGN = {"poles_per_second": [-3.0, -4.0], "u_limit": 5.0}


@pytest.fixture(scope="module")
def fit():  # noqa: ANN201
    data = simulate_dataset(C1(), trajectories=8, duration=1.0, seed=0)  # 1 kHz
    return fit_control_model(data), data


def _loops(model: object, x_eq: np.ndarray, x0: np.ndarray):  # noqa: ANN202
    ctrl = AnalyticController(model, DT, x_eq=x_eq, **DESIGN)
    return simulate_closed_loop(C1(), ctrl, x0, 4.0, substeps=4)


def test_the_input_is_pruned_from_x1_and_the_model_is_c1(fit) -> None:  # noqa: ANN001
    fit, data = fit
    assert fit.pruned == [(0, 0)]  # u acts on x2' only
    assert fit.shares[0, 0] < 0.005 < 0.5 < fit.shares[1, 0]
    # On the states it was identified on, f is C1's to 1 % (RMS) and G is (0, 1).
    x = torch.from_numpy(np.concatenate([t.x for t in data]))
    true = C1()
    error = (fit.system.f(x) - true.f(x)).pow(2).mean(0).sqrt() / true.f(x).pow(2).mean(0).sqrt()
    assert (error < 0.01).all(), error
    np.testing.assert_allclose(fit.system.G(x), true.G(x), rtol=0, atol=0.01)
    ctrl = sindyc_fl_controller(fit.system, DT, x_eq=np.zeros(2), **DESIGN)
    assert ctrl.linearization.relative_degree == (2,)


def test_sindyc_fl_settles_like_the_exact_law_and_a_poorer_library_does_not(fit) -> None:  # noqa: ANN001
    fit, data = fit
    x_eq, _ = equilibrium_at(C1(), 1.0)
    x0 = np.random.default_rng(0).uniform(-5.0, 5.0, size=(6, 2))
    width = np.array([20.0, 20.0])  # C1's box
    exact = _loops(C1(), x_eq, x0)
    m_exact = loop_metrics(exact, x_eq, width, 0.01)
    assert m_exact.settled_fraction == 1.0

    def gaps(model: object) -> tuple[float, float, float]:
        """Settling-time gap (s), largest state gap (box widths), offset (box widths)."""
        loops = _loops(model, x_eq, x0)
        m = loop_metrics(loops, x_eq, width, 0.01)
        settling = float(np.max(np.abs(m.settling_time - m_exact.settling_time)))
        return settling, float((np.abs(loops.x - exact.x) / width).max()), float(m.offset.max())

    # Settling within 3 samples of the exact law's (1-3 s), the same loops to 0.4 % of the
    # box, and no offset beyond the exact law's own (still converging at 4 s: 4.5e-4).
    settling, gap, offset = gaps(fit.system)
    assert settling < 3.5 * DT and gap < 0.004 and offset < 1e-3
    # The bounds have teeth: SINDYc without the Fourier terms (no x1 sin x2) misses each.
    poorer = {"degree": 3, "fourier": 0, "products": False, "threshold": 0.0}
    settling, gap, offset = gaps(fit_control_model(data, poorer).system)
    assert settling > 10 * DT and gap > 0.004 and offset > 1e-3


def test_benchmark_rows_and_the_run_folder_lookup(fit, tmp_path) -> None:  # noqa: ANN001
    fit, data = fit
    folder = tmp_path / "run"
    folder.mkdir()
    assert control_peers(folder, 2, (0,)).notes[0].startswith("sindyc-fl skipped: ")
    data.save(folder / "data.npz")  # a run folder's own training data
    peers = control_peers(folder, 2, (0,))
    assert set(peers.models) == {"sindyc-fl"} and not peers.notes
    assert peers.fits["sindyc-fl"]["input_pruned"] == [[0, 0]]
    assert control_peers(folder, 3, (0,)).notes  # data of another plant: a note, no row
    seen = []

    def models(system: object) -> dict:
        seen.append(system)
        return peers.models

    config = BenchmarkConfig(starts=2, duration=0.2, dt=DT, u_limit=5.0)
    out = run_control_benchmark(None, C1(), config, peer_models=models).to_dict()
    assert len(seen) == 1 and isinstance(seen[0], C1)
    for entry in out["scenarios"].values():
        assert {"analytic_exact", "analytic_wrong", "sindyc-fl", "sindyc-fl_vs_exact"} <= set(entry)
    assert "origin/sindyc-fl" in out["designs"]


def test_the_chain_structure_of_one_input() -> None:
    from flinn.evaluation.peers.sindyc import SINDYc
    from flinn.evaluation.peers.sindyc_control import CONTROL_LIBRARY, chain_structure
    from flinn.systems import C3

    data = simulate_dataset(C3(), trajectories=2, duration=0.1, seed=0)
    sindyc = SINDYc(grid=[CONTROL_LIBRARY]).fit(data)
    names = sindyc.model.feature_library.get_feature_names(["x1", "x2", "x3", "x4", "u"])
    allowed = chain_structure(sindyc.features, 4, 1)
    for i, row in enumerate(allowed):
        # x_i' may depend on x_1 .. x_{i+1}; only x4' on u.
        later = [f"x{k}" for k in range(i + 3, 5)] + (["u"] if i < 3 else [])
        kept = [name for name, ok in zip(names, row, strict=True) if ok]
        dropped = [name for name, ok in zip(names, row, strict=True) if not ok]
        assert not any(v in name for name in kept for v in later), (i, kept)
        assert all(any(v in name for v in later) for name in dropped), (i, dropped)
    assert allowed[3].all() and not allowed[0, -1]
