"""Stage-0 training stack throughput, with same-run ratios.

    .venv/bin/python benchmarks/bench_train.py --store runs/dev/panda.zarr --config tiny

Times, on the given store (or a freshly generated 3-task Panda store when --store is omitted):
- encoder pretraining (V-JEPA) samples/s, and its data loader alone (clips from RAM and straight from
  Zarr): the ratio loader / training must be >> 1 (the loader is not the bottleneck);
- stage-0 world-model training samples/s (cached latents) and the loader alone; encoding throughput
  (frames/s through the frozen encoder, the cost that caching pays once); the losses' forward and
  backward at each rollout length against re-running the forward on the growing sequence (the
  definition they equal, test_world_model);
- planner rollouts: action sequences evaluated per second at horizon 1 and 3 for a batch of
  `--sequences` sequences (`WorldModel.rollout`, key/value-cached), horizon-3 cost relative to
  horizon 1, and the speed-up over re-running the frame-causal forward on the growing sequence.
Prints one JSON object. Models are freshly initialised (throughput does not depend on the weights).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
from torch.utils.data import DataLoader  # noqa: E402

from demojepa.config import load_config  # noqa: E402
from demojepa.data import ClipDataset, EpochBatchSampler, StoreFrames, WindowDataset  # noqa: E402
from demojepa.encoder import VisionTransformer  # noqa: E402
from demojepa.train.encoder import EncoderObjective  # noqa: E402
from demojepa.train.loop import make_optimizer  # noqa: E402
from demojepa.latents import encode_source  # noqa: E402
from demojepa.train.stage0 import Stage0Objective  # noqa: E402
from demojepa.world_model import WorldModel, integrate_states  # noqa: E402
from pipelines.store import EpisodeStore  # noqa: E402


def loader_rate(ds, batch: int, workers: int, batches: int) -> float:
    sampler = EpochBatchSampler(len(ds), batch, seed=0)
    loader = DataLoader(ds, batch_sampler=sampler, num_workers=workers)
    t0, n = time.perf_counter(), 0
    for i, b in enumerate(loader):
        n += len(next(iter(b.values())))
        if i + 1 >= batches:
            break
    return n / (time.perf_counter() - t0)


def train_rate(objective, ds, batch: int, steps: int) -> float:
    params = objective.trainable()
    opt = make_optimizer(params, load_config("tiny").stage0.optim)
    loader = DataLoader(ds, batch_sampler=EpochBatchSampler(len(ds), batch, seed=0))
    it = iter(loader)
    b = next(it)
    objective.loss(b, torch.Generator().manual_seed(0))[0].backward()   # warm-up
    t0 = time.perf_counter()
    for s in range(steps):
        try:
            b = next(it)
        except StopIteration:
            it = iter(loader)
            b = next(it)
        loss, _ = objective.loss(b, torch.Generator().manual_seed(s))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return steps * batch / (time.perf_counter() - t0)


def per_second(fn, items: int, reps: int) -> float:
    """`items` x calls per second of `fn` over `reps` calls, after one warm-up call."""
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return reps * items / (time.perf_counter() - t0)


def regrown(wm, seq, states, acts, H: int):
    """The definition the key/value-cached paths equal (the losses' rollout, the planner's): the
    frame-causal forward re-run on the growing sequence `seq` (B, 1, N, D) for H frames -> (B, H, N, D)."""
    for k in range(H):
        seq = torch.cat([seq, wm(seq, states[:, :k + 1], acts[:, :k + 1])[:, -1:]], dim=1)
    return seq[:, 1:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", default=None)
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--sequences", type=int, default=256)
    args = ap.parse_args()
    cfg = load_config(args.config)
    store = args.store
    if store is None:
        from pipelines.camera import CameraSpec
        from pipelines.generate import GenerateConfig, generate
        store = os.path.join(tempfile.mkdtemp(prefix="bench_train_"), "panda.zarr")
        generate(GenerateConfig(robot="panda", tasks=["pick_and_lift", "push_button", "lift"], episodes=4,
                                camera=CameraSpec(width=cfg.encoder.img_size, height=cfg.encoder.img_size)),
                 store, workers=2)
    with EpisodeStore.open(store) as s:
        episodes = list(range(s.n_episodes))
    torch.manual_seed(0)
    out = {"config": args.config, "store": store, "threads": torch.get_num_threads()}

    # encoder pretraining
    mem = StoreFrames(store, episodes, cfg.data.key, in_memory=True, need_actions=False)
    lazy = StoreFrames(store, episodes, cfg.data.key, in_memory=False, need_actions=False)
    clips = ClipDataset(mem, cfg.pretrain.frames, cfg.pretrain.image_prob)
    B = cfg.pretrain.optim.batch_size
    enc_train = train_rate(EncoderObjective(cfg), clips, B, args.steps)
    enc_mem = loader_rate(clips, B, 0, 30)
    enc_zarr = loader_rate(ClipDataset(lazy, cfg.pretrain.frames), B, 0, 30)
    out["encoder"] = {"train_samples_per_s": enc_train, "loader_ram_samples_per_s": enc_mem,
                      "loader_zarr_samples_per_s": enc_zarr, "loader_ram_over_train": enc_mem / enc_train,
                      "loader_zarr_over_train": enc_zarr / enc_train}

    # stage 0
    encoder = VisionTransformer(cfg.encoder).eval()
    src = StoreFrames(store, episodes, cfg.data.key, in_memory=True)
    t0 = time.perf_counter()
    h = encode_source(encoder, src, "cpu")
    encode_fps = len(h) / (time.perf_counter() - t0)
    wm = WorldModel(cfg.world_model, encoder.cfg)
    windows = WindowDataset(src, cfg.stage0.frames, h)
    B0 = cfg.stage0.optim.batch_size
    wm_train = train_rate(Stage0Objective(wm, encoder, cfg), windows, B0, args.steps)
    wm_loader = loader_rate(windows, B0, 0, 50)
    wm_loader_frames = loader_rate(WindowDataset(src, cfg.stage0.frames), B0, 0, 30)
    out["stage0"] = {"train_samples_per_s": wm_train, "loader_samples_per_s": wm_loader,
                     "loader_over_train": wm_loader / wm_train, "encode_frames_per_s": encode_fps,
                     "loader_frames_samples_per_s": wm_loader_frames}

    # the rollout loss: `WorldModel.losses` (frame 0 shared with teacher forcing, then one cached frame
    # per step) against the definition it equals, the forward re-run on the growing sequence
    T = cfg.stage0.frames
    hb = h[:B0 * T].view(B0, T, *h.shape[1:])
    sb, ab = (torch.from_numpy(src.all_rows(k)[:B0 * T]).float().view(B0, T, -1) for k in ("state", "action"))

    def recompute_losses(R):
        tf = wm(hb[:, :T - 1], sb[:, :T - 1], ab[:, :T - 1])
        return (tf - hb[:, 1:]).abs().mean() + (regrown(wm, hb[:, :1], sb, ab, R) - hb[:, 1:R + 1]).abs().mean()

    wm.train()
    for R in range(2, T):
        cached = per_second(lambda: sum(wm.losses(hb, sb, ab, R).values()).backward(), B0, 5)
        base = per_second(lambda: recompute_losses(R).backward(), B0, 5)
        out["stage0"][f"rollout{R}_loss_samples_per_s"] = cached
        out["stage0"][f"rollout{R}_loss_recompute_samples_per_s"] = base
        out["stage0"][f"rollout{R}_loss_speedup"] = cached / base

    # planner rollouts
    wm.eval()
    z0, s0 = h[0], torch.from_numpy(src.all_rows("state")[0]).float()
    def recompute(acts):  # baseline: no cache
        B, H, _ = acts.shape
        states = torch.cat([s0.expand(B, 1, 7), integrate_states(s0.expand(B, 7), acts[:, :-1])], dim=1)
        return regrown(wm, z0.expand(B, 1, -1, -1), states, acts, H)

    rates, base = {}, {}
    with torch.inference_mode():
        for H in (1, 3):
            acts = 0.01 * torch.randn(args.sequences, H, 7)
            rates[H] = per_second(lambda: wm.rollout(z0, s0, acts), len(acts), 3)
            base[H] = per_second(lambda: recompute(acts), len(acts), 3)
    out["rollout"] = {"sequences": args.sequences, "h1_sequences_per_s": rates[1], "h3_sequences_per_s": rates[3],
                      "h3_cost_over_h1": rates[1] / rates[3],
                      "h3_recompute_sequences_per_s": base[3], "h3_cache_speedup": rates[3] / base[3]}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
