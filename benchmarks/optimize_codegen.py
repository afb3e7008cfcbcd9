"""``python -m benchmarks.optimize_codegen [--repeats N] [--opt -O1]``: what compiling the
per-frame dynamics of ``motion optimize`` to C would buy, before building it.

One frame's contact RNEA (``WindowNLP.node``: three configurations and the corner forces in,
the torques and the central-difference velocity and acceleration out) gives two functions
IPOPT evaluates at every iteration for every frame: the Hessian of its Lagrangian
(``lambda . node``) and its Jacobian. Each is timed in casadi's SX virtual machine, then
generated as C (``casadi.CodeGenerator``), compiled with gcc and timed again through
``casadi.external``, on the same random point; the two must agree to round-off. Prints the
compile time and the speed-ups (docs/optimize.md says what share of an iteration they are).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from motion.optimize import OptimizeConfig
from motion.optimize_nlp import WindowNLP
from robot.model import default_robot


def frame_functions(node: ca.Function) -> tuple[ca.Function, ca.Function]:
    """The Hessian of ``lambda . node`` over all of the node's inputs, and its Jacobian."""
    inputs = [ca.SX.sym(f"x{i}", node.size1_in(i)) for i in range(node.n_in())]
    outputs = node(*inputs)
    multipliers = [ca.SX.sym(f"lam{i}", out.shape[0]) for i, out in enumerate(outputs)]
    lagrangian = sum(ca.dot(lam, out) for lam, out in zip(multipliers, outputs, strict=True))
    x = ca.vertcat(*inputs)
    hessian = ca.Function("frame_hessian", [x, *multipliers], [ca.hessian(lagrangian, x)[0]])
    jacobian = ca.Function("frame_jacobian", [x], [ca.jacobian(ca.vertcat(*outputs), x)])
    return hessian, jacobian


def per_call_us(function: ca.Function, args: list, repeats: int) -> float:
    function(*args)
    start = time.perf_counter()
    for _ in range(repeats):
        function(*args)
    return (time.perf_counter() - start) / repeats * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.optimize_codegen", description=__doc__)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--opt", default="-O1", help="gcc's optimisation flag")
    args = parser.parse_args(argv)
    node = WindowNLP(default_robot(), OptimizeConfig()).node
    hessian, jacobian = frame_functions(node)
    rng = np.random.default_rng(0)
    x = np.zeros(hessian.size1_in(0))
    for start in range(0, 3 * node.size1_in(0), node.size1_in(0)):
        x[start + 3 : start + 7] = (0.0, 0.0, 0.0, 1.0)  # unit quaternions
    x += 0.01 * rng.standard_normal(x.shape)
    lam = [rng.standard_normal(hessian.size1_in(i)) for i in range(1, hessian.n_in())]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        generator = ca.CodeGenerator("frame.c")
        generator.add(hessian)
        generator.add(jacobian)
        generator.generate(tmp + "/")
        source, library = Path(tmp) / "frame.c", Path(tmp) / "frame.so"
        start = time.perf_counter()
        subprocess.run(["gcc", "-fPIC", "-shared", args.opt, str(source), "-o", str(library)], check=True)
        compile_s = time.perf_counter() - start
        for function, inputs in ((hessian, [x, *lam]), (jacobian, [x])):
            compiled = ca.external(function.name(), str(library))
            gap = float(ca.norm_inf(compiled(*inputs) - function(*inputs)))
            vm, c = per_call_us(function, inputs, args.repeats), per_call_us(compiled, inputs, args.repeats)
            rows.append((function.name(), function.n_instructions(), vm, c, gap))
        print(f"C source {source.stat().st_size / 1e6:.1f} MB, gcc {args.opt}: {compile_s:.0f} s")
    print("| function | SX instructions | SX VM (us) | compiled (us) | speed-up | largest difference |")
    print("|---|---|---|---|---|---|")
    for name, instructions, vm, c, gap in rows:
        print(f"| {name} | {instructions} | {vm:.0f} | {c:.0f} | {vm / c:.1f}x | {gap:.1e} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
