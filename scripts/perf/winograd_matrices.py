"""Derive the Winograd F(m, 5) transforms used by planner/src/kernels/winograd.rs and measure their f32 error;
at the end, the same for the 7-point lone-tile form of rows of length 4.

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


# The lone-tile form (planner/src/kernels/winograd.rs `Form::Lone`): a row of exactly 4 positions is one tile
# whose neighbours are all padding, so its outputs y_i = sum_j g_j x_{i+j-2} (x zero outside 0..3)
# are a 4 x 4 Toeplitz product. That is the transpose of Toom-Cook's 4 x 4 polynomial product: with
# E the 7 points' Vandermonde matrix for degree 3 and V the one for degree 6,
# reverse(y) = E^T [(E x) * (V^-T [0, g, 0])]. So B^T = E, G = V^-T without its first and last
# column, and A^T = E^T with its rows reversed: 7 multiplications where F(4, 5) takes 8.
def lone_mats(pts):
    E = np.array([[float(p) ** k for k in range(4)] for p in pts])
    V = np.array([[float(p) ** k for k in range(len(pts))] for p in pts])
    return E.T[::-1], np.linalg.inv(V).T[:, 1:6], E


def lone_direct(g, x):
    return np.array([sum(g[j] * x[i + j - 2] for j in range(5) if 0 <= i + j - 2 < 4) for i in range(4)])


def test_lone(pts, trials=100):
    AT, G, BT = lone_mats(pts)
    rng = np.random.default_rng(0)
    g, x = rng.standard_normal(5), rng.standard_normal(4)
    exact_err = np.abs(AT @ ((G @ g) * (BT @ x)) - lone_direct(g, x)).max()
    for cin in (64, 512):
        worst = worst_direct = 0
        for _ in range(trials):
            d = rng.standard_normal((cin, 4)).astype(np.float32)
            b = 1 / np.sqrt(5 * cin)
            w = rng.uniform(-b, b, (cin, 5)).astype(np.float32)
            exact = sum(lone_direct(w[c].astype(np.float64), d[c].astype(np.float64)) for c in range(cin))
            U = (w @ G.T.astype(np.float32)).astype(np.float32)
            Vv = (d @ BT.T.astype(np.float32)).astype(np.float32)
            y = AT.astype(np.float32) @ (U * Vv).sum(axis=0, dtype=np.float32)
            worst = max(worst, np.abs(y - exact).max())
            yd = np.zeros(4, np.float32)
            for c in range(cin):
                yd += lone_direct(w[c], d[c]).astype(np.float32)
            worst_direct = max(worst_direct, np.abs(yd - exact).max())
        print("lone tile", pts, f"cin {cin}: exact-arithmetic err {exact_err:.1e}, f32 max abs err {worst:.2e}, direct f32 err {worst_direct:.2e}")
    fr = lambda M: [[str(Fr(x).limit_denominator(1000)) for x in row] for row in M]
    print("AT", fr(AT)); print("G", fr(G)); print("BT", fr(BT))


test_lone([0, 1, -1, 2, -2, 0.5, -0.5])
