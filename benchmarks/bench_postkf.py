"""Post-KF: the batched constant-velocity filter vs filterpy's KalmanFilter looped per episode.

Both filter the same commanded positions of B episodes over T decisions, side by side in one
run, repeated (median shown). The batched filter is what `postkf` runs in eval and training:
one covariance recursion into a gain table (``GainTable``), then a (B, 6) state update per
decision with each episode's gain. The covariance-per-episode form (a (B, 6, 6) P with a
batched inverse and Joseph update each decision, what `postkf` ran before) is measured beside
it. Agreement with filterpy is checked on every decision's state (max |x| difference).
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from nkbench.models.postkf import GainTable, cv_matrices, kf_predict, kf_update


def _batched(z: np.ndarray, f, h, q, r, p0: np.ndarray) -> np.ndarray:
    b, t, _ = z.shape
    zt = torch.as_tensor(z)
    table = GainTable(f, h, q, r, torch.as_tensor(p0))  # fresh: its build is timed too
    x = torch.zeros(b, 6, dtype=torch.float64)
    x[:, :3] = zt[:, 0]
    n = torch.zeros(b, dtype=torch.long)
    xs = [x]
    for k in range(1, t):
        x = table.step(x, zt[:, k], n)
        n = n + 1
        xs.append(x)
    return torch.stack(xs, 1).numpy()


def _covariance_batched(z: np.ndarray, f, h, q, r, p0: np.ndarray) -> np.ndarray:
    b, t, _ = z.shape
    zt = torch.as_tensor(z)
    x = torch.zeros(b, 6, dtype=torch.float64)
    x[:, :3] = zt[:, 0]
    p = torch.as_tensor(p0).expand(b, 6, 6).clone()
    xs = [x]
    for k in range(1, t):
        x, p = kf_predict(x, p, f, q)
        x, p = kf_update(x, p, zt[:, k], h, r)
        xs.append(x)
    return torch.stack(xs, 1).numpy()


def _filterpy(z: np.ndarray, f, h, q, r, p0: np.ndarray) -> np.ndarray:
    from filterpy.kalman import KalmanFilter

    out = []
    for i in range(z.shape[0]):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.concatenate([z[i, 0], np.zeros(3)])[:, None]
        kf.P, kf.F, kf.H, kf.Q, kf.R = p0.copy(), f, h, q, r
        xs = [kf.x[:, 0]]
        for k in range(1, z.shape[1]):
            kf.predict()
            kf.update(z[i, k][:, None])
            xs.append(kf.x[:, 0])
        out.append(np.stack(xs))
    return np.stack(out)


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def run(b: int = 1410, t: int = 40, seed: int = 0, repeats: int = 3, threads: int = 1) -> dict:
    torch.set_num_threads(threads)  # as eval runs it (one torch thread per process)
    rng = np.random.default_rng(seed)
    z = np.cumsum(rng.normal(0, 5, (b, t, 3)), axis=1)
    f, h, q, r = cv_matrices(1.0, 4.0, 9.0)
    p0 = np.diag([9.0] * 3 + [100.0] * 3)
    fn, hn, qn, rn = (m.numpy() for m in (f, h, q, r))
    tb, tc, tf, ratios = [], [], [], []
    diff = diff_cov = 0.0
    for _ in range(repeats):  # interleaved, so load on the machine hits all alike
        xb, t_b = _timed(_batched, z, f, h, q, r, p0)
        xc, t_c = _timed(_covariance_batched, z, f, h, q, r, p0)
        xf, t_f = _timed(_filterpy, z, fn, hn, qn, rn, p0)
        tb.append(t_b)
        tc.append(t_c)
        tf.append(t_f)
        ratios.append(t_f / t_b)
        diff = max(diff, float(np.abs(xb - xf).max()))
        diff_cov = max(diff_cov, float(np.abs(xc - xf).max()))
    n = b * (t - 1)
    med = statistics.median
    return {
        "title": f"Post-KF: batched vs filterpy looped (B = {b} episodes x {t} decisions)",
        "rows": [
            ("batched, gain table (nkbench postkf)", n / med(tb), "filter updates/s"),
            ("batched, covariance per episode", n / med(tc), "filter updates/s"),
            ("filterpy KalmanFilter, looped", n / med(tf), "filter updates/s"),
            ("speed-up batched / filterpy (median of runs)", med(ratios), "x"),
            ("speed-up covariance-per-episode / filterpy", med(tf) / med(tc), "x"),
            ("max |state difference| to filterpy, every decision", diff, "m"),
            ("max |state difference|, covariance per episode", diff_cov, "m"),
        ],
        "notes": [
            f"same inputs, {repeats} interleaved repeats, medians; 1 process, "
            f"{torch.get_num_threads()} torch threads",
            "target: batched >= 100x filterpy at agreement within 1e-9 (the tests assert it)",
        ],
        "results": {"postkf_speedup_vs_filterpy": med(ratios)},
        "targets": [("Post-KF vs filterpy", "postkf_speedup_vs_filterpy", ">=", 100.0, "x")],
    }


if __name__ == "__main__":
    for row in run()["rows"]:
        print(*row)
