"""Interleaved timing of `swatch estimate` for comparing binaries: median of N runs of each
binary on each capture folder, the command's wall clock and CPU time (seconds), and the
estimate's own steps from material.json's `timings_ms` (milliseconds).

usage: python3 scripts/time_estimate.py BIN[,BIN...] CAPTURE[,CAPTURE...] N [SPEED]
"""
import json, subprocess, sys, time, statistics, os, shutil, tempfile
if len(sys.argv) < 4:
    sys.exit(__doc__)
bins = sys.argv[1].split(',')
caps = sys.argv[2].split(',')
n = int(sys.argv[3])
speed = sys.argv[4] if len(sys.argv) > 4 else 'default'
res = {}
scratch = tempfile.mkdtemp(prefix="swatch_time_")
for i in range(n):
    for cap in caps:
        for b in bins:
            out = os.path.join(scratch, f"{i}_{bins.index(b)}_{os.path.basename(cap.rstrip('/'))}")
            t0 = time.time(); r0 = os.times()
            subprocess.run([b, 'estimate', cap, '--speed', speed, '--out', out], check=True, capture_output=True)
            wall = time.time() - t0; r1 = os.times()
            cpu = (r1.children_user - r0.children_user) + (r1.children_system - r0.children_system)
            tm = json.load(open(out + '/material.json'))['timings_ms']
            res.setdefault((cap, b), []).append((wall, cpu, tm))
shutil.rmtree(scratch, ignore_errors=True)
load = open('/proc/loadavg').read().split()[:3]
print(f"speed {speed}, median of {n}, load average at the end {' '.join(load)}")
for (cap, b), rows in res.items():
    med = lambda f: statistics.median(f(r) for r in rows)
    keys = ['total', 'prefilter', 'highlight_check', 'render', 'grid', 'departures', 'preview']
    est = '  '.join(f"{k} {med(lambda r: r[2].get(k, 0)):.0f}" for k in keys)
    print(f"{os.path.basename(cap):<20} {os.path.basename(b):<22} command wall {med(lambda r: r[0]):.2f} s CPU {med(lambda r: r[1]):.2f} s | estimate ms: {est}")
