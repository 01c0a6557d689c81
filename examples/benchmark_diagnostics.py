"""The benchmark's model-free diagnostics on a synth dataset (data_specs/synth.md).

    python examples/benchmark_diagnostics.py --data data/small            # an existing dataset
    python examples/benchmark_diagnostics.py --preset small --out diag/   # generate it first

Prints, and writes to ``<out>/diagnostics.json``: the expert decisions per split and
difficulty, the privileged expert's odometry error flying closed-loop on the default drift
model (decisions 50 and 100 of Test-Seen), and the landmark-fix estimator's position error
on Test-Seen with the odometry prior alone (M = 0), the current view (M = 1) and the last
3 / 10 / 20 views. No learned model is involved.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from nkbench.dataset import Dataset
from nkbench.synth import diagnostics as D
from nkbench.synth import generate_benchmark


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, help="an existing synth dataset")
    ap.add_argument("--preset", default="small", help="preset to generate when --data is absent")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("diagnostics-out"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    data = args.data
    if data is None:
        data = generate_benchmark(
            args.out / args.preset, preset=args.preset, seed=args.seed, overwrite=True
        )
    ds = Dataset(data)
    t0 = time.perf_counter()
    hor = D.horizon(ds)
    odo = D.expert_odometry_error(ds, "test_seen", decisions=(50, 100), seed=args.seed)
    place = D.place_estimator(ds, "test_seen", memories=(0, 1, 3, 10, 20), seed=args.seed)
    result = {
        "dataset": str(data),
        "fingerprint": ds.fingerprint,
        "generator": ds.info.get("source", {}).get("generator"),
        "horizon": hor,
        "expert_odometry_error_m": {str(k): v for k, v in odo.at.items()},
        "localization": odo.config,
        "place_estimator": {
            "median_error_m": {str(k): v for k, v in place.median_error.items()},
            "mean_error_m": {str(k): v for k, v in place.mean_error.items()},
            f"median_error_m_from_decision_{place.late_from}": {
                str(k): v for k, v in place.late_median_error.items()
            },
            "frames": place.frames,
            "fix_rate": place.fix_rate,
            "gate_m": place.gate_m,
        },
        "seconds": round(time.perf_counter() - t0, 1),
    }
    (args.out / "diagnostics.json").write_text(json.dumps(result, indent=2) + "\n")
    print("Expert decisions (median [min-max]):")
    for split, by in hor.items():
        cells = ", ".join(
            f"{d} {v['median']:.0f} [{v['min']:.0f}-{v['max']:.0f}]" for d, v in by.items()
        )
        print(f"  {split:20s} {cells}")
    print("Expert on odometry, position error (m): median [p25-p75], episodes flying")
    for t, v in odo.at.items():
        print(
            f"  decision {t:3d}: {v['median']:.1f} [{v['p25']:.1f}-{v['p75']:.1f}], n={v['n']:.0f}"
        )
    print(f"Landmark-fix estimator on Test-Seen ({place.frames} frames), position error (m):")
    for m in place.median_error:
        label = "odometry only" if m == 0 else f"last {m} view(s)"
        print(
            f"  {label:16s} median {place.median_error[m]:5.2f}  mean {place.mean_error[m]:5.2f}"
            f"  median from decision {place.late_from}: {place.late_median_error[m]:5.2f}"
        )
    print(f"wrote {args.out / 'diagnostics.json'}")


if __name__ == "__main__":
    main()
