"""Speed of the autoencoder paradigms on one 1,000-frame MHAD16 sequence, 2 CPU threads.

    python bench/bench_latent.py [--frames 1000] [--threads 2] [--repeats 5] [--model PATH]

The model has the paper's architecture (256 filters × 25 frames on 17 joints × 3 = 51 channels).
Its weights do not change the cost; by default it is trained for a few epochs on the synthetic
synthetic subject of the synthetic MHAD tree (bench/_motion.py) so that the numbers come from a
real model (``--model`` uses a trained one instead, e.g. from experiments/eval_latent_published.py).
The input is that subject walking, with σ = 40 mm white noise.

Rows (ms per frame, the best of ``--repeats`` wall times, taken round robin over the methods so
that a busy spell of a shared machine does not hit all repeats of one method): AE only; TKF
(adaptive limits); TKF-A with the default iterations (the TKF included); KF-A; TKF-R; TKF-A
with the bone term and at other iteration counts; at ``--threads`` and at 1 thread. Then one
decoder step done literally (repeat, subtract the bias, transposed convolution) against the
stride-2 form the library uses. Target: TKF-A ≤ 1 ms per frame at 2 threads (the paper: 180 ms
per frame on a GTX 1080 with MATLAB). On a 2-core machine shared with other jobs, 2 torch
threads are erratic (a thread that is descheduled makes the other spin), 1 thread is steady.

Issue 26.3 rows: ``adam_step_decode_and_gradient``, the CPU time of one Adam step's decode
and its gradient at evaluate's batch shape (``--batch-takes`` takes of ``--take-frames`` frames
end to end in one stream, as the latent loop lays out an evaluate chunk), 1 thread, done
directly and by the FFT blocks the latent loop uses (``latent.BlockDecoder``), with their
largest difference; ``tkf_a_fewer_steps_rms_change_mm``, how far TKF-A's output moves when it
stops after k of its 50 steps (what "fewer iterations where converged" would cost).

Prints a table and writes bench/results/latent.json (atomically).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from _motion import training_windows, walking_mhad16
from timing import best_time_s, environment, write_results  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results" / "latent.json"
TARGET_MS_PER_FRAME = 1.0
PAPER_MS_PER_FRAME = 180.0
FPS = 30.0


def synthetic_model(seed=0):
    """A model of the default architecture, trained briefly on the synthetic figure."""
    from mhad_ext.methods.ae_train import train_autoencoder
    return train_autoencoder(training_windows(n=32, frames=120, seed=seed), "mhad16", epochs=5,
                             batch_size=8, alpha_l1=0.01, seed=seed, progress=False)


def adam_step_costs(model, takes: int, frames: int, repeats: int) -> dict:
    """CPU time [ms, best of ``repeats`` × 4, 1 thread] of one latent Adam step's decode and
    its gradient at evaluate's batch shape (``takes`` takes of ``frames`` frames end to end in
    one time-major stream of hidden units, :attr:`~mhad_ext.methods.latent.BlockDecoder.reach`
    units apart, as the latent loop lays them out; nearly all of a step), done directly (the
    stride-2 transposed convolution) and by :class:`~mhad_ext.methods.latent.BlockDecoder`
    (what the latent loop uses); CPU time, not wall, because the machine is shared.

    Also the floor the decoder's arithmetic sets: the complex product of the blocks alone (one
    per step forward, one of the same size for the gradient), its rate [GFLOP/s, 8 real flops
    per complex multiply-add] against a 1024² real float32 matrix product on the same core in
    the same run (about what one core multiplies at best), and the ms per frame that the
    products of the default 50 Adam steps alone would take."""
    import torch
    import torch.nn.functional as F

    from mhad_ext.methods.latent import DEFAULT_ITERATIONS, BlockDecoder, stream_gap

    net = model.network
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    with torch.no_grad():
        kernel = net.unpooled_kernel()
    reach = stream_gap(net.width // 2, kernel.shape[2])
    n_units = takes * (frames // 2 + reach)
    fast = BlockDecoder(kernel, net.width // 2, n_units)
    units = torch.rand(n_units, net.n_hidden, generator=torch.Generator().manual_seed(0))
    target = torch.zeros(2 * n_units, net.n_channels)

    def direct(u):
        return F.conv_transpose1d(u.T[None], kernel, stride=2, padding=net.width // 2)[0].T

    def step(decode):
        u = units.clone().requires_grad_(True)
        ((decode(u) - target) ** 2).sum().backward()

    n_blocks = -(-n_units // fast.block)
    spec = torch.randn(fast.spectrum.shape[0], n_blocks, net.n_hidden,
                       dtype=fast.spectrum.dtype, generator=torch.Generator().manual_seed(1))
    square = torch.rand(1024, 1024, generator=torch.Generator().manual_seed(2))

    def cpu_s(func):
        c0 = time.process_time()
        func()
        return time.process_time() - c0

    best = {}
    runs = (("direct", lambda: step(direct)), ("fft_blocks", lambda: step(fast)),
            ("product", lambda: torch.matmul(spec, fast.spectrum)),
            ("sgemm_1024", lambda: torch.mm(square, square)))
    for name, func in runs * 2:
        for _ in range(repeats * 2):
            best[name] = min(best.get(name, float("inf")), cpu_s(func))
    with torch.no_grad():
        ref, got = direct(units), fast(units)
    torch.set_num_threads(threads)
    product_gflop = 8 * spec.shape[0] * spec.shape[1] * net.n_hidden * fast.spectrum.shape[2] / 1e9
    return {"takes": takes, "frames_per_take": frames, "stream_units": n_units,
            "n_fft": fast.n_fft, "blocks": n_blocks,
            "direct_cpu_ms": 1000 * best["direct"],
            "fft_blocks_cpu_ms": 1000 * best["fft_blocks"],
            "direct_over_fft": best["direct"] / best["fft_blocks"],
            "max_abs_difference": float((ref - got).abs().max()),
            "output_scale": float(ref.abs().max()),
            "product_cpu_ms": 1000 * best["product"],
            "product_gflops": product_gflop / best["product"],
            "sgemm_1024_gflops": 2 * 1024 ** 3 / 1e9 / best["sgemm_1024"],
            "products_share_of_step": 2 * best["product"] / best["fft_blocks"],
            "products_of_50_steps_ms_per_frame":
                1000 * DEFAULT_ITERATIONS * 2 * best["product"] / (takes * 2 * (frames // 2))}


def fewer_steps_mm(model, x, steps) -> dict:
    """RMS change [mm] of TKF-A's output when it stops after k of its 50 Adam steps: what
    "fewer iterations where converged" would cost (issue 26.3 allows 0.1 mm)."""
    from mhad_ext.methods.latent import DEFAULT_ITERATIONS, tkf_a

    full = tkf_a(x, None, model, fps=FPS)
    return {k: float(np.sqrt(np.nanmean((tkf_a(x, None, model, fps=FPS, iterations=k)
                                         - full) ** 2)))
            for k in steps if k < DEFAULT_ITERATIONS}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--model", help="a trained MHAD16 model file (default: train a small one)")
    ap.add_argument("--batch-takes", type=int, default=40,
                    help="takes in the Adam-step row (an evaluate chunk: about 40 × 204 "
                         "frames)")
    ap.add_argument("--take-frames", type=int, default=204)
    args = ap.parse_args(argv)

    import torch
    import torch.nn.functional as F

    from mhad_ext.methods.autoencoder import MotionModel, to_network
    from mhad_ext.methods.kalman import tkf
    from mhad_ext.methods.latent import DEFAULT_ITERATIONS, ae_only, kf_a, tkf_a, tkf_r

    torch.set_num_threads(args.threads)
    model = MotionModel.load(args.model, skeleton="mhad16") if args.model else synthetic_model()
    clean = walking_mhad16(args.frames, seed=1)
    x = clean + np.random.default_rng(2).normal(0, 40, clean.shape)
    n = args.frames
    methods = {
        "ae_only": lambda: ae_only(x, None, model),
        "tkf (adaptive)": lambda: tkf(x, fps=FPS, adaptive=True),
        f"tkf_a ({DEFAULT_ITERATIONS} iterations, default)": lambda: tkf_a(x, None, model,
                                                                            fps=FPS),
        f"kf_a ({DEFAULT_ITERATIONS} iterations)": lambda: kf_a(x, None, model, fps=FPS),
        "tkf_r": lambda: tkf_r(x, None, model, fps=FPS),
        f"tkf_a ({DEFAULT_ITERATIONS} iterations, bone term)":
            lambda: tkf_a(x, None, model, fps=FPS, bone_weight=1.0),
    }
    for it in (10, 30, 100):
        if it != DEFAULT_ITERATIONS:
            methods[f"tkf_a ({it} iterations)"] = \
                lambda it=it: tkf_a(x, None, model, fps=FPS, iterations=it)
    by_threads = {}
    for threads in dict.fromkeys((args.threads, 1)):      # the asked count, then 1 for context
        torch.set_num_threads(threads)
        best = {name: float("inf") for name in methods}
        for _ in range(args.repeats):                      # round robin: a busy spell of the
            for name, func in methods.items():             # shared machine hits all methods
                t0 = time.perf_counter()
                func()
                best[name] = min(best[name], time.perf_counter() - t0)
        by_threads[threads] = {name: {"seconds": v, "ms_per_frame": 1000 * v / n}
                               for name, v in best.items()}
    torch.set_num_threads(args.threads)
    rows = by_threads[args.threads]

    net = model.network
    x_in, _ = to_network(model, x)
    with torch.no_grad():
        h = net.encode(x_in)
        kernel = net.unpooled_kernel()

    def literal():
        with torch.no_grad():
            u = h.repeat_interleave(2, dim=2) - net.encoder.bias[None, :, None]
            return F.conv_transpose1d(u, net.encoder.weight, padding=net.width // 2)

    def stride2():
        with torch.no_grad():
            return net.decode(h, kernel)
    s_lit, y_lit = best_time_s(literal, args.repeats * 4)
    s_fast, y_fast = best_time_s(stride2, args.repeats * 4)
    decoder = {"literal_ms": 1000 * s_lit, "stride2_ms": 1000 * s_fast,
               "max_abs_difference": float((y_lit - y_fast).abs().max())}

    adam_step = adam_step_costs(model, args.batch_takes, args.take_frames, args.repeats)
    converged = fewer_steps_mm(model, x, (25, 40, 45, 49))

    key = f"tkf_a ({DEFAULT_ITERATIONS} iterations, default)"
    tkf_a_ms = rows[key]["ms_per_frame"]
    report = {"frames": n, "threads": args.threads, "model": args.model or
              "trained 5 epochs on the synthetic figure", "rows": rows,
              "rows_by_threads": {str(k): v for k, v in by_threads.items()},
              "decoder_step_1000_frames": decoder, "adam_step_decode_and_gradient": adam_step,
              "tkf_a_fewer_steps_rms_change_mm": converged, "tkf_a_ms_per_frame": tkf_a_ms,
              "target_ms_per_frame": TARGET_MS_PER_FRAME, "meets_target":
              tkf_a_ms <= TARGET_MS_PER_FRAME, "paper_ms_per_frame": PAPER_MS_PER_FRAME,
              "machine": environment(torch=torch.__version__, load_average=os.getloadavg())}
    print(f"{n} frames × 16 joints, {report['threads']} threads, best of {args.repeats}")
    heads = "".join(f" {f'ms/frame @{t}':>13s}" for t in by_threads)
    print(f"{'method':45s}{heads}")
    for name in rows:
        cells = "".join(f" {by_threads[t][name]['ms_per_frame']:13.3f}" for t in by_threads)
        print(f"{name:45s}{cells}")
    print(f"decoder step: literal {decoder['literal_ms']:.1f} ms, stride-2 "
          f"{decoder['stride2_ms']:.1f} ms (max |diff| {decoder['max_abs_difference']:.2g})")
    print(f"one Adam step's decode + gradient, {adam_step['takes']} takes × "
          f"{adam_step['frames_per_take']} frames, 1 thread, CPU ms: direct "
          f"{adam_step['direct_cpu_ms']:.1f}, FFT blocks {adam_step['fft_blocks_cpu_ms']:.1f} "
          f"(×{adam_step['direct_over_fft']:.2f}; max |diff| {adam_step['max_abs_difference']:.2g}"
          f" of {adam_step['output_scale']:.3g}); its complex products "
          f"{adam_step['product_gflops']:.0f} GFLOP/s (a 1024² sgemm "
          f"{adam_step['sgemm_1024_gflops']:.0f}), {100 * adam_step['products_share_of_step']:.0f} "
          f"% of the step, {adam_step['products_of_50_steps_ms_per_frame']:.3f} ms/frame at 50 "
          "steps")
    print("TKF-A after k of 50 steps, RMS change from 50 steps [mm]: "
          + ", ".join(f"k={k}: {v:.2f}" for k, v in converged.items()))
    print(f"TKF-A: {tkf_a_ms:.3f} ms/frame (target ≤ {TARGET_MS_PER_FRAME}; paper "
          f"{PAPER_MS_PER_FRAME:g}) -> {'OK' if report['meets_target'] else 'MISSED'}")
    write_results(RESULTS, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
