"""Benchmark ASF/AMC parsing + forward kinematics against a simple per-frame loop.

    python bench/bench_asf_amc.py [--tile 10] [--repeats 3]

Input: the real CMU sample ``../shared/data/cmu/asf_amc/fairmotion/01.asf`` + ``01_01.amc``
(2751 frames at 120 Hz), repeated ``--tile`` times into one long AMC in a temporary folder
(frames renumbered), so that both readers see the same text. The benchmark needs the shared
samples and says so when they are absent.

Rows (frames per second, best of ``--repeats``):

- ``ours``: :func:`read_asf` + :func:`read_amc` (one pass over the lines, one float conversion
  of all values) and :func:`forward_kinematics_asf` (loop over the 31 bones, every step
  vectorised over frames: Rodrigues rotations about the bones' axes).
- ``per-frame loop``: the textbook reader (each frame parsed into a dict of bone -> values)
  and forward kinematics frame by frame with 3x3 Euler matrices C·M·C⁻¹, the way common ASF/AMC
  parsers do it. It is also the oracle: the two must agree to 1e-6 mm.
- ``bvh``: for scale, the project's BVH reader + FK on fairmotion's BVH conversion of the same
  motion (``../shared/data/cmu/bvh/fairmotion/01_01.bvh``), tiled the same way.

Writes bench/results/asf_amc.json (atomically) and prints a table.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
from timing import best_time_s, environment, write_results  # noqa: E402

from mhad_ext.io.asf_amc import forward_kinematics_asf, read_amc, read_asf
from mhad_ext.io.bvh import forward_kinematics, read_bvh

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[1] / "shared" / "data" / "cmu"
RESULTS = HERE / "results" / "asf_amc.json"


def tile_amc(src: Path, dst: Path, times: int) -> int:
    """Write ``src``'s frames ``times`` over into ``dst``, renumbered 1..N; returns N."""
    lines = src.read_text(encoding="latin-1").splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.strip().isdigit())
    header, body = lines[:first], lines[first:]
    frames, current = [], None
    for ln in body:
        if ln.strip().isdigit():
            current = []
            frames.append(current)
        elif ln.strip():
            current.append(ln)
    out = list(header)
    n = 0
    for _ in range(times):
        for fr in frames:
            n += 1
            out.append(str(n))
            out.extend(fr)
    dst.write_text("\n".join(out) + "\n")
    return n


def tile_bvh(src: Path, dst: Path, times: int) -> int:
    lines = src.read_text(encoding="latin-1").splitlines()
    m = next(i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION")
    rows = [ln for ln in lines[m + 3:] if ln.strip()]
    out = lines[:m + 1] + [f"Frames: {len(rows) * times}", lines[m + 2]] + rows * times
    dst.write_text("\n".join(out) + "\n")
    return len(rows) * times


# --- the per-frame peer ----------------------------------------------------------------------

def _rot(axis, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _euler(values, order):
    m = np.eye(3)
    for ax in order:
        m = _rot(ax, values.get(ax, 0.0)) @ m
    return m


def parse_amc_per_frame(path: Path) -> list[dict[str, list[float]]]:
    frames, current = [], None
    with open(path, encoding="latin-1") as fh:
        for line in fh:
            toks = line.split()
            if not toks or toks[0].startswith(("#", ":")):
                continue
            if len(toks) == 1 and toks[0].isdigit():
                current = {}
                frames.append(current)
            else:
                current[toks[0]] = [float(t) for t in toks[1:]]
    return frames


def fk_per_frame(sk, frames) -> np.ndarray:
    axes = [None] + [_euler(dict(zip("XYZ", b.axis_deg)), b.axis_order) for b in sk.bones[1:]]
    out = np.zeros((len(frames), sk.n_joints, 3))
    for f, fr in enumerate(frames):
        root = dict(zip(sk.root_order, fr["root"]))
        world = [_euler({a: root["R" + a] for a in "XYZ"}, sk.root_axis_order)]
        out[f, 0] = [root["TX"], root["TY"], root["TZ"]]
        for i in range(1, sk.n_joints):
            b, p, c = sk.bones[i], sk.parents[i], axes[i]
            vals = {d[1].upper(): v for d, v in zip(b.dof, fr.get(b.name, []))}
            m = _euler(vals, "".join(d[1].upper() for d in b.dof))
            world.append(world[p] @ c @ m @ c.T)
            out[f, i] = out[f, p] + b.length * world[i] @ b.direction
    return out * sk.length_unit_mm


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tile", type=int, default=10, help="repeat the 2751-frame motion N times")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--peer-frames", type=int, default=5000,
                    help="frames the (slow) per-frame FK is timed on; its rate is per frame")
    args = ap.parse_args(argv)
    asf = SHARED / "asf_amc" / "fairmotion" / "01.asf"
    amc_src = SHARED / "asf_amc" / "fairmotion" / "01_01.amc"
    bvh_src = SHARED / "bvh" / "fairmotion" / "01_01.bvh"
    if not (asf.is_file() and amc_src.is_file()):
        print(f"the CMU samples are not available at {SHARED} (development machines only)")
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        amc = Path(tmp) / "long.amc"
        n = tile_amc(amc_src, amc, args.tile)
        sk = read_asf(asf)
        t_parse, motion = best_time_s(lambda: read_amc(amc, sk), args.repeats)
        t_fk, pos = best_time_s(lambda: forward_kinematics_asf(sk, motion.frames), args.repeats)
        t_peer_parse, peer_frames = best_time_s(lambda: parse_amc_per_frame(amc), 1)
        k = min(n, args.peer_frames)
        t_peer_fk, peer_pos = best_time_s(lambda: fk_per_frame(sk, peer_frames[:k]), 1)
        max_diff = float(np.abs(peer_pos - pos[:k]).max())
        bvh_row = {}
        if bvh_src.is_file():
            bvh = Path(tmp) / "long.bvh"
            nb = tile_bvh(bvh_src, bvh, args.tile)
            t_bvh_read, motion_b = best_time_s(lambda: read_bvh(bvh), args.repeats)
            t_bvh_fk, _ = best_time_s(lambda: forward_kinematics(
                motion_b.skeleton, motion_b.frames, scale_to_mm=25.4 / 0.45), args.repeats)
            bvh_row = {"bvh_frames": nb, "bvh_read_s": t_bvh_read, "bvh_fk_s": t_bvh_fk,
                       "bvh_fps": nb / (t_bvh_read + t_bvh_fk)}
    peer_total_fps = 1.0 / (t_peer_parse / n + t_peer_fk / k)
    ours_total_fps = n / (t_parse + t_fk)
    report = {
        "input": "CMU 01.asf + 01_01.amc (fairmotion test data), tiled", "frames": n,
        "joints": sk.n_joints, "channels": sk.n_channels, "repeats": args.repeats,
        "ours_parse_s": t_parse, "ours_fk_s": t_fk, "ours_parse_fps": n / t_parse,
        "ours_fk_fps": n / t_fk, "ours_total_fps": ours_total_fps,
        "peer_parse_s": t_peer_parse, "peer_fk_frames": k, "peer_fk_s": t_peer_fk,
        "peer_parse_fps": n / t_peer_parse, "peer_fk_fps": k / t_peer_fk,
        "peer_total_fps": peer_total_fps, "speedup_total": ours_total_fps / peer_total_fps,
        "speedup_fk": (n / t_fk) / (k / t_peer_fk), "max_abs_diff_mm": max_diff,
        **bvh_row,
        "environment": environment(),
    }
    print(f"ASF/AMC parsing + forward kinematics, {n:,} frames x {sk.n_joints} joints")
    print(f"{'':24}{'parse fps':>12}{'FK fps':>12}{'total fps':>12}")
    print(f"{'ours (vectorised FK)':24}{n / t_parse:12,.0f}{n / t_fk:12,.0f}{ours_total_fps:12,.0f}")
    print(f"{'per-frame loop':24}{n / t_peer_parse:12,.0f}{k / t_peer_fk:12,.0f}"
          f"{peer_total_fps:12,.0f}")
    if bvh_row:
        print(f"{'BVH reader + FK':24}{nb / t_bvh_read:12,.0f}{nb / t_bvh_fk:12,.0f}"
              f"{bvh_row['bvh_fps']:12,.0f}")
    print(f"speed-up {report['speedup_total']:.1f}x overall, {report['speedup_fk']:.0f}x in FK; "
          f"max |ours - per-frame| = {max_diff:.2e} mm")
    write_results(RESULTS, report)
    return 0 if max_diff < 1e-6 else 1


if __name__ == "__main__":
    sys.exit(main())
