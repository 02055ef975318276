"""Per-view IoU of a run minus a baseline run's, against each view's prior cover (regime_cover.py).

    COVER=benchmarks/results/regime_cover_handheld32_s0.json .venv/bin/python benchmarks/reproduction/regime_percam.py \
        runs/regime-default/handheld32-s0/no_aug-L2/result.json runs/regime-default/handheld32-s0/prior-L2/result.json

Prints the mean difference, its correlation over views with the exact prior's cover, the mean
below and above the median cover, and the six least covered views.
"""
import json, sys, numpy as np
import os; cov = json.load(open(os.environ.get('COVER', 'benchmarks/results/regime_cover_handheld32_s0.json')))
pv = {(r['robust'], r['tolerance_px']): r['prior_cover_per_view'] for r in cov['rows']}
base = json.load(open(sys.argv[1]))['per_camera']
for path in sys.argv[2:]:
    other = json.load(open(path))['per_camera']
    d = {c: other[c]['iou'] - base[c]['iou'] for c in base}
    cv = pv[(0, 0.0)]
    cams = [c for c in base if c in cv]
    x = np.array([cv[c] for c in cams]); y = np.array([d[c] for c in cams])
    print(path, 'mean diff %.3f' % np.mean(list(d.values())), 'corr(cover, diff) %.2f' % np.corrcoef(x, y)[0, 1])
    lo = x < np.median(x)
    print('  views with prior cover below median (%.3f): mean diff %.3f; above: %.3f' % (np.median(x), y[lo].mean(), y[~lo].mean()))
    for c in sorted(cams, key=lambda c: cv[c])[:6]:
        print('   ', c, 'cover %.3f' % cv[c], 'diff %+.3f' % d[c], '(corrupted)' if c in cov['corrupted'] else '')
