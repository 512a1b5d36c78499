"""Method milp: the encoding against the brute-force reference, the certificate against brute
force over a grid of plans, bounds, the planner in episodes, and the errors."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stlc
from stlc.compile.arrays import ArrayRobustness
from stlc.errors import StlSynthError
from stlc.parse.analysis import horizon
from stlc.synth.config import SynthConfig
from stlc.synth.dynamics import double_integrator_euler, make_dynamics, single_integrator, unicycle
from stlc.synth.planners.milp import MilpProgram, _Encoder, _Samples, linearisation, solve_linearised, solve_milp
from stlc.synth.scenario import MilpSettings, StlScenarioError, loads_scenario
from tests.support.reference import STANDARD, rho
from tests.support.strategies import HEADER, compound

ROOT = Path(__file__).resolve().parents[3]

linear_predicates = st.one_of(
    st.builds(lambda s, op, c: f"{s} {op} {c}", st.sampled_from("xyz"), st.sampled_from([">", ">=", "<", "<="]),
              st.sampled_from(["0", "0.25", "-0.3", "0.5"])),
    st.builds(lambda a, b: f"{a} - {b} >= 0.1", st.sampled_from("xyz"), st.sampled_from("xyz")),
    st.builds(lambda a, b: f"0.5 * {a} + {b} / 2 > 0", st.sampled_from("xyz"), st.sampled_from("xyz")),
)
linear_formulas = st.recursive(st.one_of(linear_predicates, st.sampled_from(["true", "false"])), compound,
                               max_leaves=5)


def _spec(formula: str):
    return stlc.loads(HEADER + f"spec s = {formula}\n").spec("s")


def _encoded_value(spec, trace: np.ndarray, encoding: str, fixed_upto: int) -> float:
    """The encoding's optimum with the states pinned to ``trace (T, 3)``: numbers up to step
    ``fixed_upto``, variables held by their bounds after it (the path a plan's steps take)."""
    T = trace.shape[0]
    program = MilpProgram()
    first = program.continuous((T - fixed_upto - 1) * 3)
    for t in range(fixed_upto + 1, T):
        for j in range(3):
            i = first + (t - fixed_upto - 1) * 3 + j
            program.lower[i] = program.upper[i] = trace[t, j]
    boxes = np.stack([trace - 0.5, trace + 0.5], axis=-1)  # valid bounds: they contain the trace
    samples = _Samples(trace[: fixed_upto + 1], np.zeros((max(fixed_upto, 0), 0)),
                       lambda t, j: first + (t - fixed_upto - 1) * 3 + j,
                       None, boxes, np.zeros(0), np.zeros(0), T - 1)
    enc = _Encoder(spec, {"x": 0, "y": 1, "z": 2}, {}, program, samples, encoding)
    root = enc.value(spec.formula, 0)
    if root.constant:
        return float(root.expr)
    problem, w, _ = program.solve(root.expr, MilpSettings(gap=0.0))
    assert problem.status == "optimal", problem.status
    return float(problem.value)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(linear_formulas, st.sampled_from(["fewer", "bigm"]), st.integers(-1, 3), st.integers(0, 2**32 - 1))
def test_the_encoding_equals_the_brute_force_robustness(formula: str, encoding: str, fixed: int, seed: int) -> None:
    spec = _spec(formula)
    T = horizon(spec.formula) + 1
    trace = np.random.default_rng(seed).uniform(-1, 1, size=(T, 3))
    want = rho(spec.formula, {n: trace[:, i].tolist() for i, n in enumerate("xyz")}, 0, STANDARD)
    got = _encoded_value(spec, trace, encoding, min(fixed, T - 1))
    if math.isinf(want):
        assert got == want
    else:
        assert got == pytest.approx(want, abs=1e-7)


def _grid_best(spec, dyn, x0: np.ndarray, K: int, points: int) -> float:
    """The best standard robustness over every plan whose controls lie on a grid: brute force."""
    robustness = stlc.compile(spec, "standard")
    lo, hi = np.array(dyn.u_low), np.array(dyn.u_high)
    axes = [np.linspace(lo[j], hi[j], points) for j in range(dyn.m)]
    per_step = np.array(list(itertools.product(*axes)))  # (points^m, m)
    plans = np.array(list(itertools.product(range(len(per_step)), repeat=K)))
    u = torch.as_tensor(per_step[plans], dtype=torch.float64)  # (N, K, m)
    q0 = torch.as_tensor(x0, dtype=torch.float64).expand(u.shape[0], -1)
    with torch.no_grad():
        states = dyn.rollout(q0, u)
        return float(robustness(states[..., : len(spec.signals)]).max())


@pytest.mark.parametrize("formula", [
    "eventually[0, 3] (x >= 0.8 and y <= -0.2) and always[0, 3] (x <= 1 or y >= 0.4)",
    "(x <= 0.3) until[1, 3] (y >= 0.5) or always[1, 2] (x + y >= 0.6)",
    "always[0, 3] (x >= -0.5) and eventually[1, 3] historically[0, 1] (y - x >= 0.1)",
])
@pytest.mark.parametrize("encoding", ["fewer", "bigm"])
def test_the_certificate_holds_against_brute_force_over_a_grid_of_plans(formula: str, encoding: str) -> None:
    spec = stlc.loads(f"signal x, y\nspec s = {formula}\n").spec("s")
    dyn = single_integrator(bound=0.5)
    x0 = np.array([0.1, -0.1])
    result = solve_milp(spec, dyn, x0[None], settings=MilpSettings(encoding=encoding, gap=0.0))
    best_on_grid = _grid_best(spec, dyn, x0, horizon(spec.formula), points=5)
    assert result.status == "optimal"
    assert result.robustness == pytest.approx(result.objective, abs=1e-7)  # the plan achieves what was solved
    assert result.bound >= best_on_grid - 1e-7  # no plan on the grid beats the certificate
    assert result.robustness >= best_on_grid - 1e-7  # and the MILP's plan is at least as good as them all
    assert result.gap == pytest.approx(0.0, abs=1e-6)


def test_both_encodings_find_the_same_optimum_and_fewer_uses_fewer_binaries() -> None:
    spec = stlc.load(ROOT / "specs" / "stlpy" / "reach_avoid.stl").spec("reach_avoid")
    dyn = make_dynamics("double-integrator-euler", {"low": [-0.5, -0.5], "high": [0.5, 0.5]})
    bounds = {"x": (0, 10), "y": (0, 10), "vx": (-1, 1), "vy": (-1, 1)}
    x0 = np.array([[1.0, 2.0, 0.0, 0.0]])
    fewer = solve_milp(spec, dyn, x0, bounds=bounds)
    bigm = solve_milp(spec, dyn, x0, bounds=bounds, settings=MilpSettings(encoding="bigm"))
    assert fewer.status == bigm.status == "optimal"
    assert fewer.robustness == pytest.approx(0.5, abs=1e-6)  # the known optimum of stlpy's reach-avoid
    assert bigm.robustness == pytest.approx(fewer.robustness, abs=1e-6)
    assert fewer.binaries < bigm.binaries


def test_state_and_control_bounds_hold_at_every_step() -> None:
    spec = stlc.loads("signal x, y, vx, vy\nspec s = eventually[0, 12] (x >= 3 and y >= 2.5)\n").spec("s")
    dyn = double_integrator_euler(bound=0.5)
    bounds = {"vx": (-0.4, 0.4), "vy": (-0.3, 0.3), "x": (-0.5, 7.0), "ax": (-0.2, 0.5)}
    result = solve_milp(spec, dyn, np.zeros((1, 4)), bounds=bounds)
    assert result.status == "optimal" and result.robustness > 0
    for name, (lo, hi) in bounds.items():
        if name in dyn.state_names:
            values = result.states[1:, dyn.state_names.index(name)]
        else:
            values = result.controls[:, dyn.control_names.index(name)]
        assert values.min() >= lo - 1e-7 and values.max() <= hi + 1e-7, name
    assert np.abs(result.controls).max() <= 0.5 + 1e-12


def test_a_replan_keeps_the_history_and_an_unsatisfiable_spec_is_reported() -> None:
    spec = stlc.loads("signal x, y\nspec s = always[0, 4] (x <= 2) and eventually[2, 4] (x >= 1.5)\n").spec("s")
    dyn = single_integrator(bound=0.5)
    history = np.array([[0.0, 0.0], [0.4, 0.0], [0.9, 0.1]])
    result = solve_milp(spec, dyn, history, history_controls=np.array([[0.4, 0.0], [0.5, 0.1]]))
    assert np.array_equal(result.states[:3], history)
    assert result.robustness == pytest.approx(result.objective, abs=1e-9) and result.robustness > 0
    unreachable = stlc.loads("signal x, y\nspec s = eventually[0, 2] x >= 5\n").spec("s")
    hopeless = solve_milp(unreachable, dyn, np.zeros((1, 2)))
    assert hopeless.status == "optimal" and hopeless.bound < 0  # the certificate: no plan satisfies


def test_nonlinear_predicates_and_models_are_refused_with_the_place() -> None:
    doc = stlc.loads("signal x, y\nspec s = eventually[0, 3] x * y >= 1\n", "n.stl")
    with pytest.raises(StlSynthError, match="product of two signals") as info:
        solve_milp(doc.spec("s"), single_integrator(), np.zeros((1, 2)))
    assert "n.stl:2:" in str(info.value) and "direct" in str(info.value)
    circle = stlc.loads("signal x, y, theta\nspec s = eventually[0, 3] (x^2 + y^2 <= 1)\n").spec("s")
    with pytest.raises(StlSynthError, match="not linear"):
        solve_milp(circle, unicycle(), np.zeros((1, 3)))


def _write(tmp_path: Path, spec: str, scenario: str) -> Path:
    (tmp_path / "p.stl").write_text(spec)
    (tmp_path / "p.toml").write_text(scenario)
    return tmp_path / "p.stl"


SPEC = "signal x, y, vx, vy\nspec s = always[0, 8] (x <= 3) and eventually[4, 8] (x >= 2 and y >= 1)\n"
SCENARIO = """method = "milp"
semantics = "standard"
[dynamics]
name = "double-integrator-euler"
low = [-0.5, -0.5]
high = [0.5, 0.5]
[initial]
x = [0, 0.2]
[bounds]
vx = [-0.6, 0.6]
"""


def test_episodes_solve_once_without_a_disturbance_and_replan_with_one(tmp_path: Path) -> None:
    path = _write(tmp_path, SPEC, SCENARIO)
    synth = SynthConfig.from_files(path).build()
    results, summary = synth.run(3, seed=1)
    assert summary.success_rate == 1.0 and synth.planner.solves == 3
    for r in results:
        assert r.certificate["status"] == "optimal"
        assert r.robustness["standard"] == pytest.approx(r.certificate["robustness"], abs=1e-9)
        assert np.abs(r.states[:, 2]).max() <= 0.6 + 1e-7
    disturbed = _write(tmp_path, SPEC, SCENARIO + "[disturbance]\nx = [-0.02, 0.02]\n")
    synth = SynthConfig.from_files(disturbed).build()
    results, summary = synth.run(2, seed=1)
    assert synth.planner.solves > 2  # re-planned where the state left the plan
    assert all(r.rescues > 0 for r in results)


@pytest.mark.parametrize("scenario, message", [
    ("[milp]\nsolver = \"NOPE\"\n", "not an installed cvxpy MILP solver"),
    ("[milp]\nencoding = \"dense\"\n", "expected 'fewer' or 'bigm'"),
    ("[milp]\ntime_limit = 0\n", "positive number"),
    ("[milp]\nthreads = 2\n", "unknown key in \\[milp\\]"),
    ("[bounds]\nvx = [1, -1]\n", "low < high"),
    ("[bounds]\nvx = [\"a\", 1]\n", "two numbers"),
])
def test_bad_milp_and_bounds_tables_name_the_file_line_and_key(scenario: str, message: str) -> None:
    with pytest.raises(StlScenarioError, match=message) as info:
        loads_scenario("method = \"milp\"\n" + scenario, "bad.toml")
    assert "bad.toml:2:" in str(info.value) or "bad.toml:3:" in str(info.value)


def test_bounds_on_unknown_names_and_on_states_under_direct_are_errors(tmp_path: Path) -> None:
    base = SCENARIO.replace("[bounds]\nvx = [-0.6, 0.6]\n", "")
    with pytest.raises(StlSynthError, match="neither a state nor a control"):
        SynthConfig.from_files(_write(tmp_path, SPEC, base + "[bounds]\nspeed = [0, 1]\n")).build()
    with pytest.raises(StlSynthError, match="enforced by methods milp and direct"):
        SynthConfig.from_files(_write(tmp_path, SPEC, base.replace('"milp"', '"mpc"')
                                      + "[bounds]\nx = [0, 1]\n")).build()
    narrowed = SynthConfig.from_files(_write(tmp_path, SPEC, base.replace('"milp"', '"direct"')
                                             + "[bounds]\nax = [-0.2, 0.3]\n")).build()
    assert narrowed.dynamics.u_low[0] == -0.2 and narrowed.dynamics.u_high[0] == 0.3


def test_every_stlpy_translation_is_accepted_by_its_scenario() -> None:
    for stl in sorted((ROOT / "specs" / "stlpy").glob("*.stl")):
        synth = SynthConfig.from_files(stl).build()
        assert synth.K == horizon(synth.spec.formula)
        assert synth.method == ("direct" if synth.dynamics.name == "unicycle" else "milp")


def test_the_dt_of_built_in_models() -> None:
    q = torch.tensor([[1.0, 2.0, 0.3]], dtype=torch.float64)
    u = torch.tensor([[2.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(unicycle(dt=0.1).step(q, u), unicycle().step(q, 0.1 * u))
    nxt, jac = unicycle(dt=0.1).float_step([1.0, 2.0, 0.3], [2.0, 1.0])
    _, jac1 = unicycle().float_step([1.0, 2.0, 0.3], [0.2, 0.1])
    assert np.allclose(nxt, unicycle(dt=0.1).step(q, u)[0].tolist())
    assert np.allclose(jac, 0.1 * np.array(jac1))
    A, B = double_integrator_euler(dt=0.5).matrices
    assert np.array_equal(A[:2, 2:], 0.5 * np.eye(2)) and np.array_equal(B[2:], 0.5 * np.eye(2))
    assert not np.array_equal(make_dynamics("double-integrator").matrices[1], double_integrator_euler().matrices[1])
    assert np.array_equal(single_integrator(dt=0.25).matrices[1], 0.25 * np.eye(2))


DIRECT = SCENARIO.replace('method = "milp"', 'method = "direct"').replace("[bounds]\nvx = [-0.6, 0.6]\n", "")


def test_direct_seeded_by_the_milp_plan_keeps_its_margin_under_the_standard_objective(tmp_path: Path) -> None:
    path = _write(tmp_path, SPEC, DIRECT + "[solver]\nmilp_guess = \"on\"\n")
    synth = SynthConfig.from_files(path).build()
    assert synth.planner.milp_guess
    results, summary = synth.run(2, seed=3)
    for r in results:
        exact = solve_milp(synth.spec, synth.dynamics, r.states[:1])
        # the first plan is at least the MILP's (it is one of the candidates, evaluated as it is), and
        # without a disturbance the executed trajectory is that plan
        assert r.robustness["standard"] >= exact.robustness - 1e-9
    off = SynthConfig.from_files(_write(tmp_path, SPEC, DIRECT + "[solver]\nmilp_guess = \"off\"\n")).build()
    assert not off.planner.milp_guess


def test_milp_guess_is_automatic_only_where_it_applies_and_on_is_refused_elsewhere(tmp_path: Path) -> None:
    assert SynthConfig.from_files(_write(tmp_path, SPEC, DIRECT)).build().planner.milp_guess  # linear, affine
    cs1 = SynthConfig.from_files(ROOT / "specs" / "cs1.stl", dynamics="unicycle").build()
    assert not cs1.planner.milp_guess  # the unicycle is not linear: no exact seed, the case study runs as before
    assert cs1.planner.milp_seed == "linearised"  # (only where a first solve's rescue fails)
    spec = "signal x, y\nspec s = always[0, 4] (x <= 2) and eventually[2, 4] (x * x >= 1)\n"
    scenario = ('method = "direct"\nsemantics = "standard"\n[dynamics]\nname = "single-integrator"\n'
                '[solver]\nmilp_guess = "on"\n')
    with pytest.raises(StlSynthError, match="milp_guess = \"on\": .*product of two signals") as info:
        SynthConfig.from_files(_write(tmp_path, spec, scenario)).build()
    assert "p.toml:6:" in str(info.value)


def test_quadratic_costs_enter_the_direct_objective_and_milp_refuses_costs(tmp_path: Path) -> None:
    cost = "[cost]\nQ = [0, 0, 1, 1]\nR = [[2, 0], [0, 2]]\n"
    synth = SynthConfig.from_files(_write(tmp_path, SPEC, DIRECT + cost)).build()
    problem = synth.planner.problem
    history = torch.zeros(1, 1, 4, dtype=torch.float64)
    u = torch.full((1, problem.K, 2), 0.1, dtype=torch.float64)
    value, rho, _ = problem.evaluator(history, 0, 1)(u)
    states = synth.dynamics.rollout(history[:, 0], u)[0, 1:].numpy()
    by_hand = float((states[:, 2:] ** 2).sum() + 2 * (u[0].numpy() ** 2).sum())
    assert float(rho - value) == pytest.approx(by_hand, rel=1e-12)
    with pytest.raises(StlSynthError, match=r"\[cost\] Q is 3 numbers; .*4 states") as info:
        SynthConfig.from_files(_write(tmp_path, SPEC, DIRECT + "[cost]\nQ = [1, 1, 1]\n")).build()
    assert "p.toml:" in str(info.value)
    with pytest.raises(StlScenarioError, match="positive semidefinite"):
        loads_scenario("[cost]\nR = [[1, 2], [2, 1]]\n", "c.toml")
    with pytest.raises(StlScenarioError, match=">= 0"):
        loads_scenario("[cost]\nQ = [1, -1]\n", "c.toml")
    with pytest.raises(StlSynthError, match="milp maximises the standard robustness alone.*lambda") as info:
        SynthConfig.from_files(_write(tmp_path, SPEC, "lambda = 0.1\n" + SCENARIO)).build()
    assert "p.toml:1:" in str(info.value)


@pytest.mark.parametrize("guess", ["auto", "off"])
def test_direct_keeps_state_bounds_on_its_plans(tmp_path: Path, guess: str) -> None:
    bounded = DIRECT + "[bounds]\nvx = [-0.35, 0.35]\n" + f"[solver]\nmilp_guess = \"{guess}\"\n"
    synth = SynthConfig.from_files(_write(tmp_path, SPEC, bounded)).build()
    free = SynthConfig.from_files(_write(tmp_path, SPEC, DIRECT)).build()
    results, summary = synth.run(3, seed=2)
    assert summary.success_rate == 1.0
    for r in results:
        assert np.abs(r.states[:, 2]).max() <= 0.35 + 1e-9
    unbounded, _ = free.run(3, seed=2)
    assert max(np.abs(r.states[:, 2]).max() for r in unbounded) > 0.35  # the bound binds: it changed the plans


# ----------------------------------------------------------------------------- predicates on inputs

INPUTS = "signal x, y, ux, uy\n"  # the single integrator's states and controls


def _zoh_trace(states: np.ndarray, controls: np.ndarray) -> dict[str, list[float]]:
    """Signals by name, written out by hand: states as they are, controls held (the last sample
    holds the last control), the convention documented for predicates on inputs."""
    held = np.vstack([controls, controls[-1:]])
    return {"x": states[:, 0].tolist(), "y": states[:, 1].tolist(), "ux": held[:, 0].tolist(),
            "uy": held[:, 1].tolist()}


@pytest.mark.parametrize("formula", [
    "always[0, 4] (ux <= 0.2 and ux + uy >= -0.3) and eventually[2, 4] (x >= 0.5 and y <= -0.4)",
    "(ux >= 0.3) until[1, 3] (x >= 0.6) and always[0, 3] (uy <= 0.1 or y >= 0.2)",
])
@pytest.mark.parametrize("encoding", ["fewer", "bigm"])
def test_predicates_on_inputs_are_exact_and_certified_against_brute_force(formula: str, encoding: str) -> None:
    spec = stlc.loads(INPUTS + f"spec s = {formula}\n").spec("s")
    dyn = single_integrator(bound=0.5)
    x0 = np.array([0.1, -0.1])
    result = solve_milp(spec, dyn, x0[None], settings=MilpSettings(encoding=encoding, gap=0.0))
    assert result.status == "optimal" and result.robustness > 0
    by_hand = rho(spec.formula, _zoh_trace(result.states, result.controls), 0, STANDARD)
    assert result.robustness == pytest.approx(by_hand, abs=1e-9)  # compiled semantics, controls included
    assert result.objective == pytest.approx(by_hand, abs=1e-7)  # the encoding reads the same samples
    # brute force over a grid of plans (25^K of them), scored in one batch by numpy's evaluator, itself
    # held to the independent evaluator on a random sample of the plans here (and tested against it
    # everywhere in tests/compile/test_arrays.py); one plan at a time by ``rho`` took a minute
    K = horizon(spec.formula)
    axis = np.linspace(-0.5, 0.5, 5)
    per_step = np.array(list(itertools.product(axis, axis)))
    plans = np.array(list(itertools.product(range(len(per_step)), repeat=K)))
    u = per_step[plans]  # (plans, K, 2)
    q = x0 + np.concatenate([np.zeros((len(plans), 1, 2)), np.cumsum(u, axis=1)], axis=1)  # (plans, K + 1, 2)
    held = np.concatenate([u, u[:, -1:]], axis=1)  # the last sample holds the last control
    scores = ArrayRobustness(spec).at(np.concatenate([q, held], axis=2), 0)
    for i in np.random.default_rng(0).choice(len(plans), 300, replace=False):
        assert scores[i] == pytest.approx(rho(spec.formula, _zoh_trace(q[i], u[i]), 0, STANDARD), abs=1e-12)
    best = float(scores.max())
    assert best > -math.inf
    assert result.bound >= best - 1e-7 and result.robustness >= best - 1e-7


def test_a_replan_reads_the_controls_applied_so_far() -> None:
    spec = stlc.loads(INPUTS + "spec s = always[0, 4] (ux <= 0.2) and eventually[0, 4] x >= 0.3\n").spec("s")
    dyn = single_integrator(bound=0.5)
    history = np.array([[0.0, 0.0], [0.1, 0.0], [0.25, 0.0]])
    calm = solve_milp(spec, dyn, history, history_controls=np.array([[0.1, 0.0], [0.15, 0.0]]))
    assert calm.status == "optimal" and calm.robustness == pytest.approx(0.05, abs=1e-7)  # ux = 0.15 was applied
    rushed = solve_milp(spec, dyn, history, history_controls=np.array([[0.1, 0.0], [0.45, 0.0]]))
    assert rushed.bound == pytest.approx(0.2 - 0.45, abs=1e-7)  # the past input already violates: certified
    assert np.array_equal(rushed.controls[:2], [[0.1, 0.0], [0.45, 0.0]])
    with pytest.raises(ValueError, match="controls applied so far"):
        solve_milp(spec, dyn, history)
    with pytest.raises(ValueError, match="controls applied so far"):  # the linearised seed too
        solve_linearised(spec, dyn, history, np.zeros((2, 2)))


INPUT_SCENARIO = """semantics = "standard"
[dynamics]
name = "single-integrator"
bound = 0.5
[initial]
x = [0, 0.2]
[disturbance]
x = [-0.01, 0.01]
"""


@pytest.mark.parametrize("method", ["milp", "direct"])
def test_episodes_keep_predicates_on_inputs_and_score_them_with_the_applied_controls(tmp_path: Path,
                                                                                    method: str) -> None:
    path = _write(tmp_path, INPUTS + "spec s = always[0, 6] (ux <= 0.15 and ux >= -0.15) and "
                  "eventually[3, 6] (x >= 0.7)\n", f'method = "{method}"\n' + INPUT_SCENARIO)
    synth = SynthConfig.from_files(path).build()
    assert synth.reads_controls
    results, summary = synth.run(3, seed=2)
    assert summary.success_rate == 1.0
    for r in results:
        assert np.abs(r.applied[:, 0]).max() <= 0.15 + 1e-9  # the bound the spec puts on the input
        want = rho(synth.spec.formula, _zoh_trace(r.states, r.applied), 0, STANDARD)
        assert r.robustness["standard"] == pytest.approx(want, abs=1e-9)
        lower, upper, verdict = r.monitor[-1]  # the online monitor saw the controls too
        assert len(r.monitor) == synth.K + 1 and lower == pytest.approx(want, abs=1e-9) and verdict == "satisfied"


# ----------------------------------------------------------------------------- nonlinear models: linearised MILPs


def test_the_linearisation_is_the_models_first_order_term_and_exact_for_a_linear_model() -> None:
    dyn = unicycle(v=(0.0, 2.0), omega=(-1.5, 1.5))
    u = np.array([[1.0, 0.0], [1.5, 0.7], [0.5, -1.0]])  # omega = 0 included: no singular derivative
    states, A, B, c = linearisation(dyn, np.array([0.0, 0.0, 0.3]), u)
    step = lambda q, v: dyn.step(torch.as_tensor(q)[None], torch.as_tensor(v)[None])[0].numpy()  # noqa: E731
    eps = 1e-6
    for t in range(3):
        fd_A = np.stack([(step(states[t] + eps * e, u[t]) - step(states[t] - eps * e, u[t])) / (2 * eps)
                         for e in np.eye(3)], axis=1)
        fd_B = np.stack([(step(states[t], u[t] + eps * e) - step(states[t], u[t] - eps * e)) / (2 * eps)
                         for e in np.eye(2)], axis=1)
        assert np.allclose(A[t], fd_A, atol=1e-8) and np.allclose(B[t], fd_B, atol=1e-8)
        assert np.allclose(A[t] @ states[t] + B[t] @ u[t] + c[t], states[t + 1], atol=1e-12)  # exact at the plan
    linear = double_integrator_euler()
    _, A, B, c = linearisation(linear, np.array([1.0, 2.0, 0.0, 0.5]), np.full((4, 2), 0.3))
    assert np.allclose(A, linear.matrices[0]) and np.allclose(B, linear.matrices[1]) and np.allclose(c, 0)


def test_linearised_milps_turn_a_failing_plan_of_the_unicycle_into_a_satisfying_one() -> None:
    spec = stlc.loads("signal x, y, theta\nspec s = eventually[0, 8] (x >= 2 and x <= 3 and y >= 2 and y <= 3) "
                      "and always[0, 8] (x <= 1 or x >= 2 or y >= 1)\n").spec("s")
    dyn = unicycle()
    straight = np.tile([1.0, 0.0], (8, 1))  # never leaves y = 0: robustness -2
    result = solve_linearised(spec, dyn, np.zeros((1, 3)), straight)
    assert result.robustness > 0
    with torch.no_grad():
        states = dyn.rollout(torch.zeros(1, 3, dtype=torch.float64), torch.as_tensor(result.controls)[None])
        assert np.allclose(states[0].numpy(), result.states, atol=1e-12)  # the true model's trajectory
        assert result.robustness == pytest.approx(float(stlc.compile(spec, "standard")(states)[0]), abs=1e-12)
    lo, hi = np.array(dyn.u_low), np.array(dyn.u_high)
    assert (result.controls >= lo - 1e-9).all() and (result.controls <= hi + 1e-9).all()


def test_direct_picks_its_milp_seed_from_the_model_and_the_predicates(tmp_path: Path) -> None:
    base = '[dynamics]\nname = "{}"\n[initial]\nx = [0, 0.1]\n'
    affine = "signal x, y, theta\nspec s = eventually[0, 6] (x >= 2 and y >= 1)\n"
    disc = "signal x, y, theta\nspec s = eventually[0, 6] ((x - 2)^2 + (y - 1)^2 <= 0.25)\n"
    for spec, model, want in ((affine, "unicycle", "linearised"), (disc, "unicycle", None),
                              (affine.replace(", theta", ", vx, vy"), "double-integrator-euler", "exact")):
        synth = SynthConfig.from_files(_write(tmp_path, spec, 'method = "direct"\n' + base.format(model))).build()
        assert synth.planner.milp_seed == want, (model, spec)


def test_mpc_keeps_a_predicate_on_inputs_inside_its_window(tmp_path: Path) -> None:
    """With a prediction horizon (h_p = 2) MPC sees the input bound of the windows ahead; the paper's
    h_p = 0 plans window 0 alone and may then need a control beyond the bound (a property of that
    MPC, not of the inputs)."""
    path = _write(tmp_path, INPUTS + "spec s = always[0, 5] ((ux <= 0.15 and ux >= -0.15) and "
                  "eventually[0, 2] (x >= 0.2))\n", 'method = "mpc"\n' + INPUT_SCENARIO + "[mpc]\nh_p = 2\n")
    synth = SynthConfig.from_files(path).build()
    results, summary = synth.run(3, seed=3)
    assert summary.success_rate == 1.0
    for r in results:
        assert np.abs(r.applied[:6, 0]).max() <= 0.15 + 1e-9  # u_0 .. u_5: the windows' inputs (u_6 is read by none)
        want = rho(synth.spec.formula, _zoh_trace(r.states, r.applied), 0, STANDARD)
        assert r.robustness["standard"] == pytest.approx(want, abs=1e-9)


# ----------------------------------------------------------------------------- the margin stage


def _brute_force(spec, states: np.ndarray) -> float:
    """The standard robustness of ``states (T, n)`` from the definitions (the spec's signals first)."""
    names = [s.name for s in spec.signals]
    return rho(spec.formula, {n: states[:, i].tolist() for i, n in enumerate(names)}, 0, STANDARD)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from([
    "eventually[0, 3] (x >= 0.8 and y <= -0.2) and always[0, 3] (x <= 1 or y >= 0.4)",
    "(x <= 0.3) until[1, 3] (y >= 0.5) or always[1, 2] (x + y >= 0.6)",
    "always[0, 3] (x >= -0.5) and eventually[1, 3] historically[0, 1] (y - x >= 0.1)",
    "eventually[0, 4] (x >= 0.6 and x <= 0.9 and y >= 0.5) and always[0, 4] (x <= 0.2 or x >= 0.5 or y <= -0.1 "
    "or y >= 0.3)",
]), st.integers(0, 2**32 - 1))
def test_refinement_never_loses_margin_and_stays_below_the_optimum(formula: str, seed: int) -> None:
    """From any plan: the refined plan's robustness (recomputed by the definitions) is at least
    the plan's, at most the MILP's certified optimum, and its controls are in the box."""
    from stlc.synth.planners.milp import refine_margin

    spec = stlc.loads(f"signal x, y\nspec s = {formula}\n").spec("s")
    dyn = single_integrator(bound=0.5)
    x0 = np.array([0.1, -0.1])
    K = horizon(spec.formula)
    plan = np.random.default_rng(seed).uniform(-0.5, 0.5, size=(K, 2))
    got = refine_margin(spec, dyn, x0[None], plan)
    states = dynamics_of(dyn, x0, got.controls)
    assert np.allclose(states, got.states, atol=1e-12)
    assert got.robustness == pytest.approx(_brute_force(spec, states), abs=1e-9)
    assert got.before == pytest.approx(_brute_force(spec, dynamics_of(dyn, x0, plan)), abs=1e-9)
    assert got.robustness >= got.before - 1e-12
    assert (np.abs(got.controls) <= 0.5 + 1e-9).all()
    optimum = solve_milp(spec, dyn, x0[None], settings=MilpSettings(gap=0.0))
    assert got.robustness <= optimum.bound + 1e-7


def dynamics_of(dyn, x0: np.ndarray, controls: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return dyn.rollout(torch.as_tensor(x0)[None], torch.as_tensor(controls)[None])[0].numpy()


def test_refinement_raises_a_thin_margin_of_a_linear_and_of_a_nonlinear_model() -> None:
    """A plan that passes a hair from an obstacle gets the margin the fixed choices allow: for the
    double integrator the linear programs are exact; for the unicycle its linearisations, in a
    trust region, are checked on the true model."""
    from stlc.synth.planners.milp import refine_margin

    spec = stlc.loads("signal x, y, vx, vy\nspec s = eventually[0, 10] (x >= 4 and x <= 5 and y >= 4 and "
                      "y <= 5) and always[0, 10] (x <= 1.5 or x >= 3 or y <= 1.5 or y >= 3)\n").spec("s")
    dyn = double_integrator_euler(bound=0.5)
    bounds = {"vx": (-1, 1), "vy": (-1, 1)}
    K = horizon(spec.formula)
    thin = solve_milp(spec, dyn, np.zeros((1, 4)), bounds=bounds)  # the optimum, then spoilt towards a corner
    assert thin.robustness > 0.1
    got = refine_margin(spec, dyn, np.zeros((1, 4)), thin.controls * 0.93, bounds=bounds)
    assert got.before < thin.robustness and got.robustness >= got.before
    assert got.robustness == pytest.approx(thin.robustness, abs=1e-6)  # the optimum's choices: found again
    assert np.abs(got.states[:, 2:]).max() <= 1 + 1e-9  # the state bounds hold
    uni = stlc.loads("signal x, y, theta\nspec s = eventually[0, 8] (x >= 2 and x <= 3 and y >= 1 and y <= 2) "
                     "and always[0, 8] (y <= 0.8 or x >= 1.2)\n").spec("s")
    seed = solve_linearised(uni, unicycle(), np.zeros((1, 3)), np.tile([1.0, 0.2], (8, 1)))
    assert seed.robustness > 0
    better = refine_margin(uni, unicycle(), np.zeros((1, 3)), seed.controls)
    assert better.robustness > seed.robustness + 0.05 and better.rounds >= 2
    assert np.allclose(dynamics_of(unicycle(), np.zeros(3), better.controls), better.states, atol=1e-12)
    assert better.robustness == pytest.approx(_brute_force(uni, better.states), abs=1e-9)
    assert K == 10
