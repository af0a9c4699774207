"""Throughput of the synthetic recording generator, and the RFWL of its ground truth.

    nice -n 10 python benchmarks/bench_synth.py                      # 1 s at 240×320, all motions
    python benchmarks/bench_synth.py --motions curved --seconds 2 --write
    python benchmarks/bench_synth.py --rfwl-only --seconds 1         # ground-truth RFWL, curved
    python benchmarks/bench_synth.py --stages --seconds 0.2          # per-stage CPU cost

For each motion: wall and CPU time of `generate()` (events + time-dense ground truth in memory;
with --write, `synthesize()` to files instead), events/s, seconds of recording per second, the event
density and the flow statistics. CPU time is the robust figure on a shared machine. Then the RFWL
of the ground truth on a curved recording (evaedge.evaluation.metrics), as in the paper's time-dense protocol:
events of [t0, t_j] warped by F(t0→t_j), averaged over windows, for each bin j; plus the final flow
scaled linearly in time ("linear") and each 5 ms segment warped by its own bin's flow ("dense").
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from evaedge.synth.recording import SynthConfig, generate, synthesize  # noqa: E402
from evaedge.synth.motion import MOTIONS  # noqa: E402


def timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def throughput(cfg: SynthConfig, write: bool) -> dict:
    span_s = (cfg.num_windows * cfg.window_us + cfg.tau_us) / 1e6
    if write:
        with tempfile.TemporaryDirectory() as tmp:
            res, wall, cpu = timed(lambda: synthesize(tmp, cfg))
        n, rec = res.num_events, None
    else:
        rec, wall, cpu = timed(lambda: generate(cfg))
        n = len(rec.events)
    row = dict(motion=cfg.motion, events=n, wall=wall, cpu=cpu, mev_s=n / wall / 1e6,
               rec_per_wall=span_s / wall, rec_per_cpu=span_s / cpu,
               density=n / (cfg.height * cfg.width) / (span_s / 0.1))
    if rec is not None:
        final = rec.gt.flow[cfg.bins - 2::cfg.bins - 1]
        mag = np.hypot(final[:, 0], final[:, 1])
        row.update(flow_mean=float(mag.mean()), flow_p95=float(np.percentile(mag, 95)),
                   valid=float(rec.gt.valid.mean()))
    return row


def best_ms(fn, n: int = 20, rounds: int = 5) -> float:
    """Best-of-rounds CPU time per call (ms): the least disturbed by other load."""
    best = float("inf")
    for _ in range(rounds):
        cpu = time.process_time()
        for _ in range(n):
            fn()
        best = min(best, (time.process_time() - cpu) / n)
    return best * 1e3


def stages(cfg: SynthConfig) -> dict:
    """Per-stage CPU cost: scene build, render and camera per step, ground truth per frame."""
    from evaedge.synth.recording import scene_for
    from evaedge.synth.camera import CameraConfig, EventCamera

    (scene, _, build_s) = timed(lambda: scene_for(cfg))
    dt_s = cfg.tau_us / cfg.substeps * 1e-6
    frames = [scene.render(k * dt_s) for k in range(1, 101)]
    render = best_ms(lambda: scene.render(0.05), n=10)
    camera = EventCamera(scene.render(0.0), 0.0, CameraConfig(), np.random.default_rng(0))
    steps = iter(range(1, 10 ** 6))

    def step():
        k = next(steps)
        camera.step(frames[(k - 1) % 100].copy(), k * dt_s * 1e6)
    cam = best_ms(step, n=20)
    window = scene.window(0.0)
    gt = best_ms(lambda: window.at(0.05), n=5)
    per_s = (render + cam) * cfg.substeps * 1e6 / cfg.tau_us / 1e3 + gt * 1e3 / cfg.tau_us
    return dict(build=build_s, render=render, camera=cam, gt=gt, per_s=per_s)


def rfwl_report(cfg: SynthConfig) -> None:
    from evaedge.evaluation import metrics

    rec = generate(cfg)
    gt, n, (h, w) = rec.gt, cfg.bins - 1, (cfg.height, cfg.width)
    per_bin = np.zeros((cfg.num_windows, n))
    linear = np.zeros_like(per_bin)
    dense = np.zeros(cfg.num_windows)
    for win in range(cfg.num_windows):
        frames = range(win * n, (win + 1) * n)
        t0 = int(gt.window_start_us[win * n])
        image, lo = np.zeros((h, w)), t0
        for j, k in enumerate(frames, start=1):
            t1 = int(gt.t_us[k])
            ev = rec.events.time_slice(t0, t1 + 1)
            kw = dict(t0_us=t0, t1_us=t1, height=h, width=w)
            per_bin[win, j - 1] = metrics.rfwl(ev.x, ev.y, ev.t_us, ev.p, gt.flow[k], **kw)
            linear[win, j - 1] = metrics.rfwl(ev.x, ev.y, ev.t_us, ev.p,
                                              gt.flow[frames[-1]] * (j / n), **kw)
            seg = rec.events.time_slice(lo, t1 + 1)
            image += metrics.iwe(seg.x, seg.y, seg.t_us, seg.p, gt.flow[k], **kw)
            lo = t1 + 1
        plain = metrics.iwe(ev.x, ev.y, ev.t_us, ev.p, np.zeros((2, h, w)), **kw)
        dense[win] = (image / image.sum()).var() / (plain / plain.sum()).var()
    print(f"\nRFWL of ground truth, motion {cfg.motion}, {cfg.width}x{cfg.height}, "
          f"seed {cfg.seed}, {cfg.num_windows} windows of {cfg.window_us // 1000} ms, "
          f"{cfg.bins} bins")
    print(f"{'bin j':>6} {'RFWL gt':>8} {'RFWL linear':>12}")
    for j in range(n):
        print(f"{j + 1:>6} {per_bin[:, j].mean():8.3f} {linear[:, j].mean():12.3f}")
    print(f"mean over bins: gt {per_bin.mean():.3f}, linear-in-time final flow "
          f"{linear.mean():.3f}; final bin: gt {per_bin[:, -1].mean():.3f}; time-dense warp of "
          f"the window: {dense.mean():.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motions", nargs="+", default=list(MOTIONS), choices=MOTIONS)
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--bins", type=int, default=21)
    ap.add_argument("--write", action="store_true", help="time synthesize() to files instead")
    ap.add_argument("--rfwl-only", action="store_true")
    ap.add_argument("--stages", action="store_true",
                    help="also the best-of-5 CPU cost of each stage (robust under load)")
    ap.add_argument("--rfwl-motion", default="curved", choices=MOTIONS)
    args = ap.parse_args()
    base = dict(seconds=args.seconds, height=args.height, width=args.width, seed=args.seed,
                bins=args.bins)
    if not args.rfwl_only:
        what = "synthesize() to files" if args.write else "generate() in memory"
        print(f"synth {args.width}x{args.height}, {args.seconds} s, tau 5 ms, {args.bins} bins, "
              f"seed {args.seed}: {what}, numpy {np.__version__}")
        print(f"{'motion':>9} {'events':>9} {'wall s':>7} {'cpu s':>6} {'Mev/s':>6} "
              f"{'rec s/wall s':>12} {'rec s/cpu s':>11} {'ev/px/100ms':>11} {'|F| mean':>8} "
              f"{'|F| p95':>7} {'valid':>6}")
        for motion in args.motions:
            r = throughput(SynthConfig(motion=motion, **base), args.write)
            extra = (f" {r['flow_mean']:8.1f} {r['flow_p95']:7.1f} {r['valid']:6.3f}"
                     if "valid" in r else "")
            print(f"{r['motion']:>9} {r['events']:9d} {r['wall']:7.2f} {r['cpu']:6.2f} "
                  f"{r['mev_s']:6.2f} {r['rec_per_wall']:12.2f} {r['rec_per_cpu']:11.2f} "
                  f"{r['density']:11.2f}{extra}")
        if args.stages:
            print(f"\n{'motion':>9} {'scene s':>7} {'render ms/step':>14} {'camera ms/step':>14} "
                  f"{'gt ms/frame':>11} {'cpu s per rec s':>15}")
            for motion in args.motions:
                r = stages(SynthConfig(motion=motion, **base))
                print(f"{motion:>9} {r['build']:7.2f} {r['render']:14.3f} {r['camera']:14.3f} "
                      f"{r['gt']:11.2f} {r['per_s']:15.2f}")
    rfwl_report(SynthConfig(motion=args.rfwl_motion, **base))


if __name__ == "__main__":
    main()
