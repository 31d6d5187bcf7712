#!/usr/bin/env python3
"""Calibrates the profile intervals of src/estimate/uncertainty.rs on dev-capture fits.

Input: the JSON lines `cargo bench --bench devset` appends to $DEVSET_DUMP (one per capture
and setting: truth, estimate, every profile fit). The interval rule is the one in
uncertainty.rs: m where loss <= min x (1 + tolerance), piecewise linear in log m; the albedos'
range over that interval, widened by `floor` x value (+ `spec_floor` for rho_s). Prints, for
each tolerance, the smallest floors whose intervals hold the truth (all five parameters at
once) on at least the target share of the captures of the chosen half.

    python3 scripts/calibrate_uncertainty.py /tmp/dump.jsonl [--half Tuned] [--target 0.85]
"""
import json
import math
import sys


def intervals(fits, tol, floor, spec_floor, rng=(0.005, 0.3)):
    pts = sorted(((f["roughness"], f["loss"], f["diffuse_albedo"], f["specular_albedo"]) for f in fits), key=lambda p: p[0])
    k = min(range(len(pts)), key=lambda i: pts[i][1])
    limit = pts[k][1] * (1 + tol) + 1e-6
    inside = [pts[k]]

    def cross(a, b):
        t = min(max((limit - a[1]) / (b[1] - a[1]), 0.0), 1.0)
        lerp = lambda x, y: x + t * (y - x)
        return (math.exp(lerp(math.log(a[0]), math.log(b[0]))), limit, [lerp(a[2][c], b[2][c]) for c in range(3)], lerp(a[3], b[3]))

    lo_m, hi_m = rng
    for j in range(k - 1, -1, -1):
        if pts[j][1] > limit:
            c = cross(pts[j + 1], pts[j])
            inside.append(c)
            lo_m = c[0]
            break
        inside.append(pts[j])
    for j in range(k + 1, len(pts)):
        if pts[j][1] > limit:
            c = cross(pts[j - 1], pts[j])
            inside.append(c)
            hi_m = c[0]
            break
        inside.append(pts[j])
    d = []
    for c in range(3):
        a, b = min(p[2][c] for p in inside), max(p[2][c] for p in inside)
        d.append((a - floor * b, b + floor * b))
    a, b = min(p[3] for p in inside), max(p[3] for p in inside)
    s = (a - floor * b - spec_floor, b + floor * b + spec_floor)
    return d, s, (lo_m, hi_m)


def covered(row, tol, floor, spec_floor):
    d, s, m = intervals(row["fits"], tol, floor, spec_floor)
    t = row["truth"]
    ok_d = all(d[c][0] <= t["diffuse_albedo"][c] <= d[c][1] for c in range(3))
    ok_s = s[0] <= t["specular_albedo"] <= s[1]
    ok_m = m[0] <= t["roughness"] <= m[1]
    return ok_d and ok_s and ok_m, (ok_d, ok_s, ok_m), m


def main():
    path = sys.argv[1]
    half = sys.argv[sys.argv.index("--half") + 1] if "--half" in sys.argv else "Tuned"
    target = float(sys.argv[sys.argv.index("--target") + 1]) if "--target" in sys.argv else 0.85
    rows = [json.loads(l) for l in open(path)]
    rows = [r for r in rows if half == "all" or r["half"] == half]
    print(f"{len(rows)} captures ({half}), target joint coverage {target:.0%}")
    for tol in [0.02, 0.05, 0.08, 0.1, 0.13, 0.16, 0.2, 0.25, 0.3, 0.4]:
        best = None
        for floor in [0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1, 0.12, 0.15]:
            for spec_floor in [0.002, 0.005, 0.008, 0.01, 0.015, 0.02, 0.03]:
                res = [covered(r, tol, floor, spec_floor) for r in rows]
                cov = sum(c[0] for c in res) / len(rows)
                if cov >= target:
                    cost = floor * 5 + spec_floor * 20
                    if best is None or cost < best[0]:
                        best = (cost, floor, spec_floor, cov, res)
        res = [covered(r, tol, 0.02, 0.002) for r in rows]
        m_cov = sum(c[1][2] for c in res) / len(rows)
        ratios = sorted(c[2][1] / c[2][0] for c in res)
        if best:
            print(f"tol {tol:.2f}: m alone {m_cov:.0%} (median interval ratio {ratios[len(ratios)//2]:.2f}); "
                  f"floor {best[1]:.2f}, spec_floor {best[2]:.3f} -> joint {best[3]:.0%}")
        else:
            print(f"tol {tol:.2f}: m alone {m_cov:.0%} (median interval ratio {ratios[len(ratios)//2]:.2f}); no floors reach {target:.0%}")


if __name__ == "__main__":
    main()
