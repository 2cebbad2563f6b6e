import json, sys
from pathlib import Path
import numpy as np
for d in sorted(Path(sys.argv[1]).iterdir()):
    t = np.loadtxt(d / "truth.csv", delimiter=",", skiprows=1)
    tt = t[:, 0] - t[0, 0]
    m = tt > 2
    px, tx = t[m, 5] / 4, t[m, 3] / 4
    dp = np.diff(px)
    mv = np.abs(dp) > 0.5
    rev = (np.diff(np.sign(dp[mv])) != 0).mean() if mv.sum() > 2 else float("nan")
    travel = np.abs(dp).sum() / max(np.abs(np.diff(tx)).sum(), 1e-9)
    e = np.hypot(t[m, 1], t[m, 2])
    print(f"{d.name:45s} reversals {rev:5.2f} camera/target travel {travel:5.2f} median|e| {np.median(e):6.1f} p90|e| {np.percentile(e,90):6.1f}")
