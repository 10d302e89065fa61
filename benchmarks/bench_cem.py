"""CEM planning latency per action (Algorithm 1), with the batched rollout against a per-sample loop.

    .venv/bin/python benchmarks/bench_cem.py --config tiny [--checkpoint runs/eval/s2] [--threads 2]

For N in {50, 100, 200} samples and H in {1, 3}: the median wall time of one `CEMPlanner.plan` call
(`--iterations` CEM iterations, one batched world-model rollout of all N sequences per iteration),
over `--repeats` calls after a warm-up, i.e. the planning latency per executed action. In the same
run, the same CEM with the N sequences rolled out one at a time (`PerSamplePlanner`), and the
speed-up of batching; and the same CEM (N = `--loop-samples`, each H) with the attention's 3-D RoPE
done the previous way (`rope3d_slices`: per axis, pairs swapped by stack / flatten, then cos / sin
multiplies) against today's one complex multiply (`demojepa.layers.rope3d`), and under bfloat16
autocast, each as a ratio measured in the same run; and the cost of the closed loop's on-policy prediction
(`CEMPlanner.predict`, one sequence per executed action) as a share of the plan's. Also the encoder cost per
observed frame, and both models' parameter
counts, to set beside V-JEPA 2-AC's ~16 s per action (ViT-g encoder ~1 B + 300 M predictor, GPU).
Prints one JSON object. Models are freshly initialised unless --checkpoint is given (latency does
not depend on the weights).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

import demojepa.layers
from demojepa.config import load_config
from demojepa.encoder import VisionTransformer
from demojepa.cem import CEMPlanner, bf16_pays
from demojepa.world_model import WorldModel


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


class PerSamplePlanner(CEMPlanner):
    """The same CEM, with every sequence rolled out through the world model on its own."""

    @torch.inference_mode()
    def energies(self, z_t, s_t, goal, actions):
        return torch.cat([super(PerSamplePlanner, self).energies(z_t, s_t, goal, a[None]) for a in actions])


def rope3d_slices(x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """The RoPE of `demojepa.layers.rope3d` as it was first written (same values): per axis block, the
    pairs swapped with stack / flatten and multiplied by repeated cos / sin tables, then concatenated."""
    d = demojepa.layers.rope_dims(x.shape[-1])
    parts = []
    for i in range(3):
        xi, p = x[..., i * d:(i + 1) * d], pos[..., i]
        omega = 1.0 / 10000 ** (torch.arange(d // 2, dtype=torch.float32) / (d / 2))
        freq = p.to(torch.float32).unsqueeze(-1) * omega
        if freq.ndim == 3:
            freq = freq.unsqueeze(1)
        cos, sin = freq.cos().repeat_interleave(2, dim=-1), freq.sin().repeat_interleave(2, dim=-1)
        y1, y2 = xi.unflatten(-1, (-1, 2)).unbind(-1)
        parts.append(xi * cos + torch.stack((-y2, y1), dim=-1).flatten(-2) * sin)
    return torch.cat(parts + [x[..., 3 * d:]], dim=-1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--checkpoint", default=None, help="a stage-0 / stage-2 run (default: fresh models)")
    ap.add_argument("--iterations", type=int, default=None, help="CEM iterations (default: the config's)")
    ap.add_argument("--samples", type=int, nargs="+", default=[50, 100, 200])
    ap.add_argument("--horizons", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--loop-samples", type=int, default=50, help="N of the per-sample-loop comparison")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_config(args.config)
    if args.checkpoint:
        from demojepa.runs import load_world_model

        encoder, wm, _ = load_world_model(args.checkpoint)
    else:
        torch.manual_seed(0)
        encoder = VisionTransformer(cfg.encoder).eval()
        wm = WorldModel(cfg.world_model, cfg.encoder).eval()
    iters = args.iterations or cfg.plan.iterations
    size = cfg.encoder.img_size
    rgb = torch.randint(0, 255, (1, 1, size, size, 3), dtype=torch.uint8)
    with torch.inference_mode():
        z_t = encoder.latents(rgb)[0, 0]
        goal = encoder.latents(torch.randint(0, 255, (1, 1, size, size, 3), dtype=torch.uint8))[0, 0]
    s_t = torch.tensor([-0.1, 0.0, 1.0, 3.14, 0.0, 0.0, 0.0])
    out = {"config": args.config, "threads": torch.get_num_threads(), "iterations": iters,
           "elites_fraction": cfg.plan.elites / cfg.plan.samples, "tokens_per_frame": z_t.shape[0],
           "encoder_params_M": sum(p.numel() for p in encoder.parameters()) / 1e6,
           "world_model_params_M": sum(p.numel() for p in wm.parameters()) / 1e6,
           # whether this CPU has bfloat16 kernels: without them the planner ignores plan.bf16 (cem.bf16_pays)
           "bf16_kernels": bf16_pays("cpu")}
    with torch.inference_mode():
        out["encode_ms_per_frame"] = 1e3 * median_time(lambda: encoder.latents(rgb), args.repeats)
    rows = []
    for H in args.horizons:
        for N in args.samples:
            pc = cfg.plan.model_copy(update={"samples": N, "horizon": H, "iterations": iters,
                                             "elites": max(1, round(N * cfg.plan.elites / cfg.plan.samples))})
            planner = CEMPlanner(pc, wm)
            gen = torch.Generator().manual_seed(0)
            row = {"samples": N, "horizon": H,
                   "ms_per_action": 1e3 * median_time(lambda: planner.plan(z_t, s_t, goal, gen), args.repeats)}
            if N == args.loop_samples:
                looped = PerSamplePlanner(pc, wm)
                loop_s = median_time(lambda: looped.plan(z_t, s_t, goal, gen), max(1, args.repeats // 2))
                row["ms_per_action_per_sample_loop"] = 1e3 * loop_s
                row["batched_speedup"] = loop_s * 1e3 / row["ms_per_action"]
                fast, demojepa.layers.rope3d = demojepa.layers.rope3d, rope3d_slices
                try:
                    slices_s = median_time(lambda: planner.plan(z_t, s_t, goal, gen), args.repeats)
                finally:
                    demojepa.layers.rope3d = fast
                row["ms_per_action_rope_slices"] = 1e3 * slices_s
                row["rope_speedup"] = slices_s * 1e3 / row["ms_per_action"]
                # the planner's own autocast (plan.bf16), forced on: an outer autocast would be switched off
                # inside by the planner's `enabled=self.bf16` (pays only where the CPU has bf16 matmuls)
                bf16 = CEMPlanner(pc, wm)
                bf16.bf16 = True
                bf16_s = median_time(lambda: bf16.plan(z_t, s_t, goal, gen), args.repeats)
                row["ms_per_action_bf16_autocast"] = 1e3 * bf16_s
                row["bf16_autocast_speedup"] = row["ms_per_action"] / (1e3 * bf16_s)
                # the closed loop's on-policy figures: one one-sequence prediction per executed action
                a = torch.zeros(7)
                row["ms_onpolicy_predict"] = 1e3 * median_time(lambda: planner.predict(z_t, s_t, a), args.repeats)
                row["onpolicy_predict_share"] = row["ms_onpolicy_predict"] / row["ms_per_action"]
            rows.append(row)
    out["plans"] = rows
    out["vjepa2_ac_reference"] = {"s_per_action": 16, "hardware": "one GPU", "note": "V-JEPA 2-AC: ViT-g encoder "
                                  "(~1 B parameters) + ~300 M-parameter action-conditioned predictor"}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
