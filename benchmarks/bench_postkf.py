"""Post-KF: the batched constant-velocity filter vs filterpy's KalmanFilter looped per episode.

Both filter the same commanded positions of B episodes over T decisions; the batched filter is
what `postkf` runs in eval. Agreement is checked on the way (max |x| difference).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from nkbench.models.postkf import cv_matrices, kf_predict, kf_update


def _batched(z: np.ndarray, f, h, q, r, p0: np.ndarray) -> np.ndarray:
    b, t, _ = z.shape
    x = torch.zeros(b, 6, dtype=torch.float64)
    x[:, :3] = torch.as_tensor(z[:, 0])
    p = torch.as_tensor(p0).expand(b, 6, 6).clone()
    zt = torch.as_tensor(z)
    for k in range(1, t):
        x, p = kf_predict(x, p, f, q)
        x, p = kf_update(x, p, zt[:, k], h, r)
    return x.numpy()


def _filterpy(z: np.ndarray, f, h, q, r, p0: np.ndarray) -> np.ndarray:
    from filterpy.kalman import KalmanFilter

    out = []
    for i in range(z.shape[0]):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.concatenate([z[i, 0], np.zeros(3)])[:, None]
        kf.P, kf.F, kf.H, kf.Q, kf.R = p0.copy(), f, h, q, r
        for k in range(1, z.shape[1]):
            kf.predict()
            kf.update(z[i, k][:, None])
        out.append(kf.x[:, 0])
    return np.stack(out)


def run(b: int = 1410, t: int = 40, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    z = np.cumsum(rng.normal(0, 5, (b, t, 3)), axis=1)
    f, h, q, r = cv_matrices(1.0, 4.0, 9.0)
    p0 = np.diag([9.0] * 3 + [100.0] * 3)
    t0 = time.perf_counter()
    xb = _batched(z, f, h, q, r, p0)
    tb = time.perf_counter() - t0
    fn, hn, qn, rn = (m.numpy() for m in (f, h, q, r))
    t0 = time.perf_counter()
    xf = _filterpy(z, fn, hn, qn, rn, p0)
    tf = time.perf_counter() - t0
    n = b * (t - 1)
    return {
        "title": f"Post-KF: batched vs filterpy looped (B = {b} episodes x {t} decisions)",
        "rows": [
            ("batched (torch, float64)", n / tb, "filter updates/s"),
            ("filterpy KalmanFilter, looped", n / tf, "filter updates/s"),
            ("speed-up batched / filterpy", tf / tb, "x"),
            ("max |state difference|", float(np.abs(xb - xf).max()), "m"),
        ],
        "notes": ["same inputs; the difference row is the 1e-9 agreement the tests assert"],
    }


if __name__ == "__main__":
    for row in run()["rows"]:
        print(*row)
