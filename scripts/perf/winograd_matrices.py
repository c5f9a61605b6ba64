"""Derive the Winograd F(m, 5) transforms used by models/src/winograd.rs and measure their f32 error.

For the points 0, +-1, +-2, +-1/2 and infinity: A^T and G as in Lavin and Gray (2016), B^T solved so that
A^T [(G g) * (B^T d)] is the 5-tap correlation. Prints the matrices as fractions and, over 200 random tiles
of 64 input channels (inputs N(0,1), weights U(+-1/sqrt(5*64))), the max abs error of the f32 Winograd form and
of the f32 direct form against float64. Needs numpy: .venv/bin/pip install numpy; run
.venv/bin/python scripts/perf/winograd_matrices.py
"""
import numpy as np
from fractions import Fraction as Fr
def mats(m, r, pts):
    n = m + r - 1
    assert len(pts) == n - 1
    # A^T (m x n), G (n x r) a la Lavin (wincnn), B^T solved.
    AT = np.zeros((m, n)); G = np.zeros((n, r))
    for j, p in enumerate(pts):
        f = np.prod([p - q for q in pts if q != p])
        for i in range(m): AT[i, j] = p ** i
        for k in range(r): G[j, k] = p ** k / f
    AT[m - 1, n - 1] = 1; G[n - 1, r - 1] = 1
    # Solve B^T: sum_t AT[i,t] G[t,k] BT[t,j] = delta(j == i+k)
    rows, rhs = [], []
    for i in range(m):
        for k in range(r):
            for j in range(n):
                row = np.zeros((n, n))
                for t in range(n): row[t, j] = AT[i, t] * G[t, k]
                rows.append(row.ravel()); rhs.append(1.0 if j == i + k else 0.0)
    sol, res, rank, _ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    BT = sol.reshape(n, n)
    err = np.abs(np.array(rows) @ sol - np.array(rhs)).max()
    return AT, G, BT, err
def test(m, r, pts, trials=200):
    AT, G, BT, err = mats(m, r, pts)
    n = m + r - 1
    rng = np.random.default_rng(0)
    worst = 0; worst_rel = 0
    for _ in range(trials):
        cin = 64
        d = rng.standard_normal((cin, n)).astype(np.float32)
        g = (rng.uniform(-1, 1, (cin, r)) / np.sqrt(cin * r)).astype(np.float32)
        exact = sum(np.array([np.dot(g[c].astype(np.float64), d[c, i:i + r].astype(np.float64)) for i in range(m)]) for c in range(cin))
        U = (G.astype(np.float32) @ g.T).astype(np.float32)   # n x cin
        V = (BT.astype(np.float32) @ d.T).astype(np.float32)  # n x cin
        M = (U * V).sum(axis=1, dtype=np.float32)
        y = AT.astype(np.float32) @ M
        worst = max(worst, np.abs(y - exact).max())
        direct = sum((g[c][None, :] * np.stack([d[c, i:i + r] for i in range(m)])).sum(1, dtype=np.float32) for c in range(cin))
        worst_rel = max(worst_rel, np.abs(direct - exact).max())
    print(m, r, pts, "solve err", err, "winograd max abs err", worst, "direct f32 err", worst_rel)
    return AT, G, BT
for m, pts in [(2, [0, 1, -1, 2, -2]), (4, [0, 1, -1, 2, -2, 0.5, -0.5]), (3, [0,1,-1,2,-2,0.5])]:
    AT, G, BT = test(m, 5, pts)
    fr = lambda M: [[str(Fr(x).limit_denominator(1000)) for x in row] for row in M]
    print("AT", fr(AT)); print("G", fr(G)); print("BT", fr(BT))
