#!/usr/bin/env python3
"""Brake orbits of the point-mass double pendulum with scipy's solve_ivp (DOP853), for the
speed comparison in BENCHMARKS.md (engine section). Not part of CI.

Same orbits and tolerances as `cargo bench -p eigenorbit-orbits --bench engine`:
symmetric quarter-period shooting (unknowns q0, tau; equations q(tau) = 0, U(q0) = E), Newton
with a forward-difference Jacobian (the usual scipy approach: two extra integrations per
iteration; the tau column is qdot(tau)), continuation in energy from the linear mode with the
previous orbit as the guess (Newton at 1e-9 along the way), final Newton with rtol = atol = 1e-13,
then a full-period re-integration for closure. Usage: python3 bench/scipy_brake.py
"""
import json
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import eigh

G = 9.81
MU11, MU12, MU22 = 2.0, 1.0, 1.0  # m = l = 1: mu_ab of the absolute-angle mass matrix
BETA = np.array([2.0, 1.0])
U_MAX = 2.0 * G * BETA.sum()


def rhs(_t, x):
    q1, q2, v1, v2 = x
    th1, th2 = q1, q1 + q2
    w1, w2 = v1, v1 + v2
    s, c = np.sin(th1 - th2), np.cos(th1 - th2)
    r1 = -(MU12 * s * w2 * w2 + G * BETA[0] * np.sin(th1))
    r2 = -(-MU12 * s * w1 * w1 + G * BETA[1] * np.sin(th2))
    m12 = MU12 * c
    det = MU11 * MU22 - m12 * m12
    a1 = (MU22 * r1 - m12 * r2) / det
    a2 = (-m12 * r1 + MU11 * r2) / det
    return [v1, v2, a1, a2 - a1]


def potential(q):
    th = np.array([q[0], q[0] + q[1]])
    return G * float(BETA @ (1.0 - np.cos(th)))


def grad_u(q):
    th1, th2 = q[0], q[0] + q[1]
    g1, g2 = G * BETA[0] * np.sin(th1), G * BETA[1] * np.sin(th2)
    return np.array([g1 + g2, g2])


def linear_modes():
    s = np.array([[1.0, 0.0], [1.0, 1.0]])
    m0 = s.T @ np.array([[MU11, MU12], [MU12, MU22]]) @ s
    k0 = s.T @ np.diag(G * BETA) @ s
    w2, v = eigh(k0, m0)
    return np.sqrt(w2), v  # columns mass-normalised


def flow(x0, t, tol):
    return solve_ivp(rhs, (0.0, t), x0, method="DOP853", rtol=tol, atol=tol).y[:, -1]


def newton(q0, tau, e, tol, itol, max_iter=30):
    for _ in range(max_iter):
        x = flow([q0[0], q0[1], 0.0, 0.0], tau, itol)
        f = np.array([x[0], x[1], (potential(q0) - e) / U_MAX])
        if np.max(np.abs(f)) <= tol:
            return q0, tau
        j = np.zeros((3, 3))
        h = 1e-7
        for c in range(2):
            qp = q0.copy()
            qp[c] += h
            xp = flow([qp[0], qp[1], 0.0, 0.0], tau, itol)
            j[0:2, c] = (xp[0:2] - x[0:2]) / h
        j[0:2, 2] = x[2:4]
        j[2, 0:2] = grad_u(q0) / U_MAX
        d = np.linalg.solve(j, -f)
        q0 = q0 + d[0:2]
        tau = tau + d[2]
    raise RuntimeError(f"Newton did not converge at E = {e}")


def family(mode, energies, final_tol=1e-13):
    omega, v = linear_modes()
    w, shape = omega[mode - 1], v[:, mode - 1]
    e0 = min(1e-6 * U_MAX, 0.5 * energies[0])
    q0, tau = shape * np.sqrt(2 * e0) / w, np.pi / (2 * w)
    q0, tau = newton(q0, tau, e0, 1e-11, 1e-12)
    prev = (e0, q0, tau)
    out = []
    # Natural-parameter continuation: geometric energy steps (×4) out of the linear regime up
    # to 1 J, then steps of at most 2 J, each requested energy on the path; a secant predictor
    # (amplitude scaling for the first step) keeps the guesses close, as the pseudo-arclength
    # steps of the Rust solver do.
    path = []
    e = e0
    while e * 4 < min(1.0, energies[0]):
        e *= 4
        path.append(e)
    for e in energies:
        last = path[-1] if path else e0
        n = max(1, int(np.ceil((e - last) / 2.0)))
        path += [last + (e - last) * (k + 1) / n for k in range(n)]
    targets = set(energies)
    hist = [prev]
    for e in path:
        if len(hist) >= 2:
            (ea, qa, ta), (eb, qb, tb) = hist[-2], hist[-1]
            w_ = (e - eb) / (eb - ea)
            qg, tg = qb + (qb - qa) * w_, tb + (tb - ta) * w_
        else:
            eb, qb, tg = hist[-1]
            qg = qb * np.sqrt(e / eb)
        if e in targets:
            q0, tau = newton(qg, tg, e, 1e-12, final_tol)
            x0 = [q0[0], q0[1], 0.0, 0.0]
            xt = flow(x0, 4 * tau, final_tol)
            out.append({"energy": e, "period": 4 * tau, "q0": list(q0),
                        "closure": float(np.linalg.norm(xt - np.array(x0)))})
        else:
            q0, tau = newton(qg, tg, e, 1e-9, 1e-9)
        hist.append((e, q0, tau))
    return out


def timed(f, reps):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        r = f()
        ts.append(time.perf_counter() - t)
    ts.sort()
    return ts[len(ts) // 2] * 1e3, r


def main():
    res = {}
    for mode, e in [(1, 5.0), (2, 5.0), (1, 20.0), (2, 20.0)]:
        ms, r = timed(lambda: family(mode, [e]), 3)
        res[f"orbit mode {mode} E {e}"] = {"ms": ms, "period": r[0]["period"], "closure": r[0]["closure"]}
        print(f"orbit mode {mode} E = {e} J: {ms:.1f} ms, T = {r[0]['period']:.12f} s, "
              f"closure {r[0]['closure']:.1e}", flush=True)
    for mode in (1, 2):
        grid = [40.0 * k / 100 for k in range(1, 101)]
        ms, r = timed(lambda: family(mode, grid), 1)
        worst = max(o["closure"] for o in r)
        res[f"family mode {mode} to 40 J"] = {"ms": ms, "orbits": len(r), "worst_closure": worst,
                                             "period_at_40": r[-1]["period"]}
        print(f"family mode {mode}, 100 energies to 40 J: {ms:.0f} ms, worst closure {worst:.1e}, "
              f"T(40 J) = {r[-1]['period']:.12f} s", flush=True)
    json.dump(res, sys.stdout if "--json" in sys.argv else open("/dev/null", "w"), indent=1)


if __name__ == "__main__":
    main()
