#!/usr/bin/env python3
"""Peer baselines for issue 6: the LFC model exported by `coordinator export-model`, run with
scipy's solve_ivp (RK45 and LSODA) and with a plain numpy exact-discretisation loop.

The system is the one the Rust simulator runs (see the model file's "description"): per step k
each law maps its own area's x(k) to mu(k); the tie-line flow is re-anchored to the angles; the
8 states of every area (7 + angle) are integrated over one step with mu(k), the disturbances d(k)
and the neighbours' frequency coupling held (zero-order hold). solve_ivp integrates that
continuous dynamics step by step (restarted at every step, since the input is piecewise
constant; one call covers all areas: a block-diagonal linear system with constant input);
the numpy loop uses the exact ZOH matrices from scipy.linalg.expm.

Usage:
  python3 scripts/peers/scipy_baseline.py --model results/bench/model.json --out peers.json
  (get the model with `coordinator export-model deploy/scenarios/paper.toml --out model.json`)

Dependencies: numpy and scipy. If they are missing, the script creates a venv
($LFC_PEERS_VENV, default target/peers-venv beside the repository root), installs both from
PyPI there and re-runs itself with that interpreter.
"""

import argparse
import json
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))

sys.path.insert(0, HERE)
import peer_venv  # noqa: E402

peer_venv.ensure(["numpy", "scipy"], ["numpy", "scipy"], "peers")

import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402
from scipy.linalg import expm  # noqa: E402

TIE, FREQ, ANGLE = 0, 1, 7


class Model:
    def __init__(self, doc):
        self.doc = doc
        self.h = doc["step_s"]
        self.steps = doc["steps"]
        self.n = len(doc["areas"])
        n = self.n
        # Per-area 8-state A and 8x5 G (inputs: mu, load, pv, wind, neighbour coupling).
        self.a8 = np.zeros((n, 8, 8))
        self.g8 = np.zeros((n, 8, 5))
        self.own = np.zeros(n)
        self.nb = []
        for i, ar in enumerate(doc["areas"]):
            a = np.array(ar["a"])
            self.a8[i, :7, :7] = a
            self.a8[i, ANGLE, FREQ] = 1.0
            self.g8[i, :7, 0] = ar["b"]
            self.g8[i, :7, 1:4] = np.array(ar["e"])
            self.g8[i, TIE, 4] = -1.0
            self.own[i] = ar["own_coupling_per_s"]
            self.nb.append([(x["area_index"], x["coupling_per_s"]) for x in ar["neighbours"]])
        # Block-diagonal whole-system matrices for solve_ivp.
        self.a_blk = np.zeros((8 * n, 8 * n))
        for i in range(n):
            self.a_blk[8 * i:8 * i + 8, 8 * i:8 * i + 8] = self.a8[i]
        # Disturbances per step: (n, steps+1, 3).
        self.d = np.zeros((n, self.steps + 1, 3))
        for i, changes in enumerate(doc["disturbance_changes"]):
            for j, c in enumerate(changes):
                k0 = int(c[0])
                k1 = int(changes[j + 1][0]) if j + 1 < len(changes) else self.steps + 1
                self.d[i, k0:k1, :] = c[1:4]


def make_law(kind, p):
    """A closure x(7) -> mu with its own integral state; mirrors controller-node/src/laws.rs."""
    if kind == "pi":
        kp, ki, beta, period = p["kp"], p["ki"], p["beta"], p["period_s"]
        st = {"integral": 0.0}

        def pi(x):
            ace = beta * x[FREQ] + x[TIE]
            mu = -(kp * ace + ki * st["integral"])
            st["integral"] += period * ace
            return mu

        return pi
    row = [float(v) for v in p["row"]]
    row_a = [float(v) for v in p["row_a"]]
    nz = [k for k in range(7) if row[k] != 0.0]
    inv_row_b, l1, l2, alpha = p["inv_row_b"], p["lambda1"], p["lambda2"], p["alpha"]
    eta1, eta2, phi, period = p["eta1"], p["eta2"], p["boundary_layer"], p["period_s"]
    st = {"integral": 0.0}

    def sig(v):
        return 0.0 if v == 0.0 else math.copysign(abs(v) ** alpha, v)

    def gitsmc(x):
        s = sum(row[k] * x[k] for k in range(7))
        terminal = sum(row[k] * sig(x[k]) for k in nz)
        theta = s + st["integral"]
        integrand = l1 * s + l2 * terminal
        equivalent = sum(row_a[k] * x[k] for k in range(7)) + integrand
        if phi > 0.0:
            sw = min(1.0, max(-1.0, theta / phi))
        else:
            sw = 0.0 if theta == 0.0 else math.copysign(1.0, theta)
        st["integral"] += period * integrand
        return -inv_row_b * (equivalent + eta1 * theta + eta2 * sw)

    return gitsmc


def step_inputs(m, z, k, laws):
    """Re-anchored start states z~ (n,8) and held inputs u (n,5) of step k from states z (n,8)."""
    n = m.n
    zt = z.copy()
    u = np.empty((n, 5))
    for i in range(n):
        x = z[i, :7].tolist()
        mu = laws[i](x)
        cpl = 0.0
        ang = 0.0
        for j, c in m.nb[i]:
            cpl += c * z[j, FREQ]
            ang += c * z[j, ANGLE]
        if m.nb[i]:
            zt[i, TIE] = m.own[i] * z[i, ANGLE] - ang
        u[i, 0] = mu
        u[i, 1:4] = m.d[i, k]
        u[i, 4] = cpl
    return zt, u


def indices(m, freq, tie):
    """Trapezoid over the step grid of the area sums, as coordinator/src/indices.rs."""
    t = np.arange(m.steps + 1) * m.h
    absum = (np.abs(freq) + np.abs(tie)).sum(axis=0)
    sq = (freq * freq + tie * tie).sum(axis=0)

    def trap(y):
        return float(np.sum(0.5 * np.diff(t) * (y[1:] + y[:-1])))

    return {"ISE": trap(sq), "IAE": trap(absum), "ITSE": trap(sq * t), "ITAE": trap(absum * t)}


def run_ivp(m, kind, method, rtol, atol):
    laws = [make_law(kind, p) for p in m.doc["controllers"][kind]["areas"]]
    n = m.n
    z = np.zeros((n, 8))
    freq = np.zeros((n, m.steps + 1))
    tie = np.zeros((n, m.steps + 1))
    a_blk = m.a_blk
    nfev = 0
    for k in range(m.steps + 1):
        freq[:, k] = z[:, FREQ]
        tie[:, k] = z[:, TIE]
        if k == m.steps:
            break
        zt, u = step_inputs(m, z, k, laws)
        c = np.einsum("nij,nj->ni", m.g8, u).reshape(-1)

        def rhs(_t, y, c=c):
            return a_blk @ y + c

        kw = {"jac": lambda _t, _y: a_blk} if method == "LSODA" else {}
        sol = solve_ivp(rhs, (0.0, m.h), zt.reshape(-1), method=method, rtol=rtol, atol=atol, **kw)
        if not sol.success:
            raise RuntimeError(f"solve_ivp {method} failed at step {k}: {sol.message}")
        nfev += sol.nfev
        z = sol.y[:, -1].reshape(n, 8)
    return indices(m, freq, tie), nfev


def run_expm(m, kind):
    laws = [make_law(kind, p) for p in m.doc["controllers"][kind]["areas"]]
    n = m.n
    phi = np.zeros((n, 8, 8))
    gam = np.zeros((n, 8, 5))
    for i in range(n):
        aug = np.zeros((13, 13))
        aug[:8, :8] = m.a8[i] * m.h
        aug[:8, 8:] = m.g8[i] * m.h
        e = expm(aug)
        phi[i] = e[:8, :8]
        gam[i] = e[:8, 8:]
    z = np.zeros((n, 8))
    freq = np.zeros((n, m.steps + 1))
    tie = np.zeros((n, m.steps + 1))
    for k in range(m.steps + 1):
        freq[:, k] = z[:, FREQ]
        tie[:, k] = z[:, TIE]
        if k == m.steps:
            break
        zt, u = step_inputs(m, z, k, laws)
        z = np.einsum("nij,nj->ni", phi, zt) + np.einsum("nij,nj->ni", gam, u)
    return indices(m, freq, tie)


def max_rel(ours, ref):
    return max(abs(ours[k] - ref[k]) / abs(ref[k]) for k in ("ISE", "IAE", "ITSE", "ITAE"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--out")
    ap.add_argument("--controllers", default="gitsmc,pi")
    ap.add_argument("--methods", default="RK45,LSODA,numpy_expm")
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--atol", type=float, default=1e-9)
    ap.add_argument("--quick", action="store_true",
                    help="only the pairs the targets need: GITSMC with RK45, PI with LSODA, plus numpy")
    args = ap.parse_args()
    with open(args.model) as f:
        m = Model(json.load(f))
    pairs = [(c, meth) for c in args.controllers.split(",") for meth in args.methods.split(",")]
    if args.quick:
        pairs = [p for p in pairs if p in {("gitsmc", "RK45"), ("pi", "LSODA")} or p[1] == "numpy_expm"]
    runs = {}
    for ctrl, meth in pairs:
        ref = m.doc["controllers"][ctrl]["reference_indices"]
        t0 = time.perf_counter()
        entry = {}
        if meth == "numpy_expm":
            got = run_expm(m, ctrl)
        else:
            got, nfev = run_ivp(m, ctrl, meth, args.rtol, args.atol)
            entry.update({"rtol": args.rtol, "atol": args.atol, "nfev": nfev})
        wall = time.perf_counter() - t0
        entry.update({"wall_s": wall, "indices": got, "max_rel_diff": max_rel(got, ref)})
        runs.setdefault(ctrl, {})[meth] = entry
        print(f"[peers] {ctrl:<7} {meth:<10} {wall:8.2f} s  max rel diff of indices {entry['max_rel_diff']:.2e}",
              file=sys.stderr)
    out = {
        "schema": "lfc-peers/1",
        "scenario": m.doc["scenario"],
        "areas": m.n,
        "steps": m.steps,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "reference": {c: m.doc["controllers"][c]["reference_indices"] for c in m.doc["controllers"]},
        "runs": runs,
    }
    text = json.dumps(out, indent=2)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
