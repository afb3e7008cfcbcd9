"""``python -m benchmarks.optimize_codegen [--repeats N]``: what compiling the per-frame
dynamics of ``motion optimize`` to C buys per call (``--compiled``).

One frame's contact RNEA (``WindowNLP.node``: three configurations and the corner forces in,
the torques and the central-difference velocity and acceleration out) gives the two functions
``motion.optimize_compiled`` compiles: the node's Jacobian and the Hessian of
``mu . node + c |a|^2``. Each is timed in casadi's SX virtual machine and compiled (the
project's own ``compile_functions``, into a fresh cache, so the compile is timed too), on the
same random point; the two must agree to round-off. Prints the compile time and the
speed-ups (docs/optimize.md says what share of an iteration they are).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from motion.optimize import OptimizeConfig
from motion.optimize_compiled import GCC_FLAGS, compile_functions, frame_functions
from motion.optimize_nlp import WindowNLP
from robot.model import default_robot


def per_call_us(function: ca.Function, args: list, repeats: int) -> float:
    """Microseconds a call, the calls made in one mapped evaluation as IPOPT's are (one Python
    call a frame would time the conversion of its nine arguments, not the function)."""
    mapped = function.map(repeats)
    tiled = [ca.DM(np.tile(np.reshape(a, (-1, 1)), (1, repeats))) for a in args]
    mapped(*tiled)
    start = time.perf_counter()
    mapped(*tiled)
    return (time.perf_counter() - start) / repeats * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.optimize_codegen", description=__doc__)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)
    node = WindowNLP(default_robot(), OptimizeConfig()).node
    jacobian, hessian = frame_functions(node)
    rng = np.random.default_rng(0)
    x = [rng.standard_normal(node.size1_in(i)) * 0.01 for i in range(node.n_in())]
    for q in x[:3]:
        q[3:7] += (0.0, 0.0, 0.0, 1.0)  # unit quaternions, roughly
    weights = [rng.standard_normal(hessian.size1_in(i)) for i in range(node.n_in(), hessian.n_in())]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()  # a cache of its own: the compile is timed, never reused
        library = compile_functions([jacobian, hessian], cache=Path(tmp))
        compile_s = time.perf_counter() - start
        for function, inputs in ((hessian, [*x, *weights]), (jacobian, x)):
            compiled = ca.external(function.name(), str(library))
            gap = float(ca.norm_inf(compiled(*inputs) - function(*inputs)))
            vm, c = per_call_us(function, inputs, args.repeats), per_call_us(compiled, inputs, args.repeats)
            rows.append((function.name(), function.n_instructions(), vm, c, gap))
        print(f"gcc {' '.join(GCC_FLAGS)}: {compile_s:.0f} s (with casadi's code generation)")
    print("| function | SX instructions | SX VM (us) | compiled (us) | speed-up | largest difference |")
    print("|---|---|---|---|---|---|")
    for name, instructions, vm, c, gap in rows:
        print(f"| {name} | {instructions} | {vm:.0f} | {c:.0f} | {vm / c:.1f}x | {gap:.1e} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
