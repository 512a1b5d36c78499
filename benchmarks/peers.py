"""Peer STL tools timed on the same traces as stlc; one job per process.

Run as ``python peers.py TOOL JOB_JSON`` by ``robustness.py``, each tool in its own interpreter
(rtamt pins antlr4 4.7, PyTeLo needs 4.13, so one interpreter cannot import both). A job gives
the formula as a small tree, the trace shape and seed; the worker rebuilds the traces with the
same numpy generator, times the whole robustness signal, and prints JSON with the median time
and the first values (for a cross-check of the results). This file does not import stlc.
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np


def traces(job: dict) -> np.ndarray:
    rng = np.random.default_rng(job["seed"])
    return rng.uniform(job["low"], job["high"], size=(job["batch"], job["length"], len(job["signals"])))


def _pred_text(node: dict, names: list[str], mul: str = "*") -> str:
    coef, const = node["coef"], node["const"]
    terms = [(c, n) for c, n in zip(coef, names) if c != 0]
    if len(terms) == 1 and terms[0][0] == 1.0:
        return f"{terms[0][1]} >= {-const!r}"
    if len(terms) == 1 and terms[0][0] == -1.0:
        return f"{terms[0][1]} <= {const!r}"
    body = " + ".join(f"{c!r} {mul} {n}" for c, n in terms)
    return f"{body} + {const!r} >= 0" if const >= 0 else f"{body} - {-const!r} >= 0"


def rtamt_text(node: dict, names: list[str]) -> str:
    op = node["op"]
    t = lambda n: rtamt_text(n, names)  # noqa: E731
    if op == "pred":
        return f"({_pred_text(node, names)})"
    if op == "not":
        return f"(not {t(node['child'])})"
    if op in ("and", "or"):
        return "(" + f" {op} ".join(t(c) for c in node["children"]) + ")"
    if op in ("always", "eventually"):
        return f"({op}[{node['a']}:{node['b']}]({t(node['child'])}))"
    if op == "until":
        return f"({t(node['left'])} until[{node['a']}:{node['b']}] {t(node['right'])})"
    raise ValueError(op)


def pytelo_text(node: dict, names: list[str], derived: dict[str, tuple[int, float]]) -> str:
    """PyTeLo's syntax. Its predicates compare one variable with a threshold, so ``c*v + d >= 0``
    becomes ``v_c >= -d`` (or ``v_c <= d`` for c < 0) over a derived column ``v_c = |c| v``, which
    ``derived`` collects; the robustness is the same number."""
    op = node["op"]
    t = lambda n: pytelo_text(n, names, derived)  # noqa: E731
    if op == "pred":
        terms = [(c, i) for i, c in enumerate(node["coef"]) if c != 0]
        if len(terms) != 1:
            raise ValueError("PyTeLo predicates compare one variable with a threshold")
        c, i = terms[0]
        name = names[i] if abs(c) == 1 else f"{names[i]}_{len(derived)}"
        derived[name] = (i, abs(c))
        const = node["const"]
        return f"({name} >= {-const!r})" if c > 0 else f"({name} <= {const!r})"
    if op == "not":
        return f"(! {t(node['child'])})"
    if op in ("and", "or"):
        word = " && " if op == "and" else " || "
        return "(" + word.join(t(c) for c in node["children"]) + ")"
    if op in ("always", "eventually"):
        return f"({'G' if op == 'always' else 'F'}[{node['a']}, {node['b']}] {t(node['child'])})"
    if op == "until":
        return f"({t(node['left'])} U[{node['a']}, {node['b']}] {t(node['right'])})"
    raise ValueError(op)


def timed(fn, repeats: int) -> tuple[float, object]:
    out = fn()  # warm-up, and the result for the cross-check
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def run_rtamt(job: dict) -> dict:
    import rtamt

    x = traces(job)[0]
    spec = rtamt.StlDiscreteTimeSpecification()
    for name in job["signals"]:
        spec.declare_var(name, "float")
    spec.spec = rtamt_text(job["tree"], job["signals"])
    spec.parse()
    data = {"time": list(range(x.shape[0]))}
    data.update({n: x[:, i].tolist() for i, n in enumerate(job["signals"])})
    seconds, out = timed(lambda: spec.evaluate(data), job["repeats"])
    values = [v for _, v in out][: job["length"] - job["horizon"]]
    return {"seconds": seconds, "head": values[:8], "count": len(values)}


def run_pytelo(job: dict) -> dict:
    from pytelo._internal.Trace import Trace
    from pytelo.stl import to_ast

    x = traces(job)[0]
    derived: dict[str, tuple[int, float]] = {}
    formula = to_ast(pytelo_text(job["tree"], job["signals"], derived))
    # 'linear' interpolation is exact at the integer sample times ('nearest' returns the previous sample)
    trace = Trace(list(derived), np.arange(x.shape[0]), [scale * x[:, i] for i, scale in derived.values()],
                  kind="linear")
    times = np.arange(job["length"] - job["horizon"])
    seconds, out = timed(lambda: formula.robustness(trace, times), job["repeats"])
    return {"seconds": seconds, "head": np.asarray(out)[:8].tolist(), "count": int(np.asarray(out).size)}


def run_stlcgpp(job: dict) -> dict:
    import torch
    from stlcgpp import formula as F

    def build(node: dict):
        op = node["op"]
        if op == "pred":
            coef = torch.tensor(node["coef"], dtype=torch.float32)
            const = float(node["const"])
            return F.GreaterThan(F.Predicate("p", lambda s, c=coef, d=const: s @ c + d), 0.0)
        if op == "not":
            return F.Negation(build(node["child"]))
        if op in ("and", "or"):
            parts = [build(c) for c in node["children"]]
            out = parts[0]
            for p in parts[1:]:
                out = F.And(out, p) if op == "and" else F.Or(out, p)
            return out
        if op == "always":
            return F.Always(build(node["child"]), interval=[node["a"], node["b"]])
        if op == "eventually":
            return F.Eventually(build(node["child"]), interval=[node["a"], node["b"]])
        if op == "until":
            return F.Until(build(node["left"]), build(node["right"]), interval=[node["a"], node["b"]])
        raise ValueError(op)

    torch.set_num_threads(job.get("threads", torch.get_num_threads()))
    x = torch.from_numpy(traces(job)[0]).float()  # stlcg++ works in float32 only
    formula = build(job["tree"])
    with torch.no_grad():
        seconds, out = timed(lambda: formula.robustness_trace(x), job["repeats"])
    values = out[: job["length"] - job["horizon"]].tolist()
    return {"seconds": seconds, "head": values[:8], "count": len(values)}


if __name__ == "__main__":
    tool, job = sys.argv[1], json.loads(sys.argv[2])
    result = {"rtamt": run_rtamt, "pytelo": run_pytelo, "stlcgpp": run_stlcgpp}[tool](job)
    print(json.dumps(result))
