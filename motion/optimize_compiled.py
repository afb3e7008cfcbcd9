"""The window NLP's dynamics derivatives from compiled C (``OptimizeConfig.compiled``).

Most of an IPOPT iteration of ``motion optimize`` is the Hessian of the Lagrangian and the
constraints' Jacobian, and most of those is the per-frame contact RNEA
(``WindowNLP.node``), evaluated in casadi's SX virtual machine
(``benchmarks/optimize_codegen.py``: compiled, 11-16x faster). Here one frame's Jacobian of
the node and the Hessian of ``mu . node + c |acc|^2`` are generated as C, compiled with
gcc once per robot and configuration (cached on disk, keyed by the source's hash), and
the window's Jacobian and Hessian are assembled from the frames' blocks.

Why the assembly is exact: the window's constraints and cost are written over the node's
outputs N = (tau, v, a) as if they were free, and they are linear in tau and v and in a
except for the cost's ``w |a|^2``, with no product of N and the configuration. So, with
``g(x, N)`` and ``f(x, N)``::

    dg/dx        = dg/dx|_N + G_N dN/dx                  (G_N = dg/dN, a constant)
    d2L/dx2      = d2L/dx2|_N + sum_k d2/dz_k2 (mu_k . node(z_k) + sigma w |a_k|^2)

where ``mu = G_N^T lambda`` split per frame and ``z_k`` is frame k's three
configurations and its corner forces. The first terms (kinematics, friction, feet) stay
casadi's own, expanded to SX; the node's terms are the compiled blocks.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

CACHE_ENV = "KUNGFUBOT_CACHE"  # where compiled derivatives are kept (default: ~/.cache/kungfubot)
GCC_FLAGS = ("-O1", "-fPIC", "-shared")


def cache_dir() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "kungfubot")


class CompiledFrame:
    """One frame's node derivatives, compiled: ``jacobian(qp, q, qn, f)`` (the node's three
    outputs stacked, against the four inputs stacked) and ``hessian(qp, q, qn, f, mu_tau,
    mu_v, mu_a, c)``, the upper triangle of the Hessian of ``mu_tau . tau + mu_v . v + mu_a . a
    + c |a|^2`` against the stacked inputs."""

    def __init__(self, node: ca.Function):
        jacobian, hessian = frame_functions(node)
        library = compile_functions([jacobian, hessian])
        self.jacobian = ca.external("frame_jacobian", str(library))
        self.hessian = ca.external("frame_hessian", str(library))
        self.sizes = [node.size1_in(i) for i in range(node.n_in())]
        self.output_sizes = [node.size1_out(i) for i in range(node.n_out())]


def frame_functions(node: ca.Function) -> tuple[ca.Function, ca.Function]:
    """The two SX functions ``CompiledFrame`` compiles (its docstring says what they are)."""
    inputs = [ca.SX.sym(f"in{i}", node.size1_in(i)) for i in range(node.n_in())]
    outputs = node(*inputs)
    z, stacked = ca.vertcat(*inputs), ca.vertcat(*outputs)
    multipliers = [ca.SX.sym(f"mu{i}", out.shape[0]) for i, out in enumerate(outputs)]
    weight = ca.SX.sym("c")
    lagrangian = sum(ca.dot(mu, out) for mu, out in zip(multipliers, outputs, strict=True))
    lagrangian += weight * ca.sumsqr(outputs[-1])
    jacobian = ca.Function("frame_jacobian", inputs, [ca.jacobian(stacked, z)])
    hessian = ca.Function(
        "frame_hessian", [*inputs, *multipliers, weight], [ca.triu(ca.hessian(lagrangian, z)[0])]
    )
    return jacobian, hessian


def compile_functions(functions: list[ca.Function], cache: Path | None = None) -> Path:
    """A shared library of ``functions`` (casadi's C code generator, then gcc), from the
    cache (``cache``, else ``cache_dir()``) when the same source was compiled before."""
    if shutil.which("gcc") is None:
        raise RuntimeError("compiled derivatives (--compiled) need gcc on the PATH; run without --compiled")
    with tempfile.TemporaryDirectory() as tmp:
        generator = ca.CodeGenerator("frame.c")
        for function in functions:
            generator.add(function)
        generator.generate(tmp + "/")
        source = Path(tmp) / "frame.c"
        digest = hashlib.sha256(source.read_bytes() + " ".join(GCC_FLAGS).encode()).hexdigest()[:16]
        library = (cache or cache_dir()) / f"optimize-{digest}.so"
        if library.exists():
            return library
        library.parent.mkdir(parents=True, exist_ok=True)
        partial = Path(tmp) / "frame.so"
        subprocess.run(["gcc", *GCC_FLAGS, str(source), "-o", str(partial)], check=True)
        staged = library.with_suffix(f".{os.getpid()}.partial")  # on the cache's file system
        shutil.move(str(partial), staged)
        os.replace(staged, library)  # whole or absent for a run beside this one
    return library


class Scatter:
    """Sums blocks into one sparse matrix: block k's nonzero (r, c) lands on
    (rows[k][r], cols[k][c]). Built once; applied to the nonzeros of the blocks side by side
    (a casadi map's output, block after block)."""

    def __init__(self, block: ca.Sparsity, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]):
        local_rows, local_cols = (np.asarray(v) for v in block.get_triplet())
        global_rows = rows[:, local_rows].reshape(-1)
        global_cols = cols[:, local_cols].reshape(-1)
        keys = global_cols * shape[0] + global_rows  # casadi's nonzero order: column-major
        unique, owner = np.unique(keys, return_inverse=True)
        self.sparsity = ca.Sparsity.triplet(
            shape[0], shape[1], (unique % shape[0]).tolist(), (unique // shape[0]).tolist()
        )
        self.sum = ca.DM.triplet(
            owner.tolist(), list(range(len(keys))), ca.DM.ones(len(keys)), len(unique), len(keys)
        )

    def __call__(self, blocks: ca.MX) -> ca.MX:
        return ca.MX(self.sparsity, ca.mtimes(self.sum, blocks.nz[:]))


def derivative_functions(
    frame: CompiledFrame,
    n_frames: int,
    threads: int,
    x: ca.MX,
    p: ca.MX,
    outputs: ca.MX,
    node_values: ca.MX,
    g: ca.MX,
    cost: ca.MX,
    acceleration_weight: float,
) -> tuple[ca.Function, ca.Function]:
    """nlpsol's ``jac_g`` (x, p) -> (g, dg/dx) and ``hess_lag`` (x, p, lam_f, lam_g) ->
    triu(d2L/dx2) for a window of ``n_frames``, where ``g`` and ``cost`` are written over
    ``x``, ``p`` and the node outputs as the free symbol ``outputs`` (tau, v, a of every
    interior frame, each (nv, K - 2) flattened column-major, one after the other), and
    ``node_values`` is the same vector computed from ``x`` (the node mapped over the
    frames), which the functions put in its place."""
    nq, nf = frame.sizes[0], frame.sizes[3]
    nv = frame.output_sizes[0]
    inner = n_frames - 2
    nx = x.shape[0]
    Q = ca.reshape(x[: nq * n_frames], nq, n_frames)
    F = ca.reshape(x[nq * n_frames :], nf, n_frames)
    args = (Q[:, :-2], Q[:, 1:-1], Q[:, 2:], F[:, 1:-1])
    mapped = (lambda f: f.map(inner, "thread", threads)) if threads > 1 else (lambda f: f.map(inner))
    # frame k's stacked inputs: q_k, q_k+1, q_k+2 and the forces of frame k+1, in x
    frames = np.arange(inner)[:, None]
    z_index = np.hstack(
        [
            frames * nq + np.arange(3 * nq)[None, :],
            nq * n_frames + (frames + 1) * nf + np.arange(nf)[None, :],
        ]
    )
    out_index = np.hstack([j * nv * inner + frames * nv + np.arange(nv)[None, :] for j in range(3)])
    jacobian_scatter = Scatter(frame.jacobian.sparsity_out(0), out_index, z_index, (3 * nv * inner, nx))
    hessian_scatter = Scatter(frame.hessian.sparsity_out(0), z_index, z_index, (nx, nx))
    rest_jacobian = ca.Function("rest_jacobian", [x, p, outputs], [ca.jacobian(g, x)]).expand()
    g_of_outputs = ca.Function("g_outputs", [x, p, outputs], [ca.jacobian(g, outputs)]).expand()
    G_N = ca.sparsify(g_of_outputs(np.zeros(nx), np.zeros(p.shape[0]), np.zeros(outputs.shape[0])))
    g_value = ca.Function("g", [x, p, outputs], [g]).expand()(x, p, node_values)
    jacobian = rest_jacobian(x, p, node_values) + ca.mtimes(
        G_N, jacobian_scatter(mapped(frame.jacobian)(*args))
    )
    jac_g = ca.Function("jac_g", [x, p], [g_value, jacobian])
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
    lagrangian = lam_f * cost + ca.dot(lam_g, g)
    rest_hessian = ca.Function(
        "rest_hessian", [x, p, outputs, lam_f, lam_g], [ca.triu(ca.hessian(lagrangian, x)[0])]
    ).expand()
    mu = ca.mtimes(G_N.T, lam_g)
    mus = [ca.reshape(mu[j * nv * inner : (j + 1) * nv * inner], nv, inner) for j in range(3)]
    blocks = mapped(frame.hessian)(*args, *mus, lam_f * acceleration_weight)
    hessian = rest_hessian(x, p, node_values, lam_f, lam_g) + hessian_scatter(blocks)
    hess_lag = ca.Function("hess_lag", [x, p, lam_f, lam_g], [ca.triu(hessian)])
    return jac_g, hess_lag
