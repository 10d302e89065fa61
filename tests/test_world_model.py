"""Encoder, V-JEPA masking, world model: shapes, causality, state integration, configs, V-JEPA 2 layout."""

import numpy as np
import pytest
import torch

from demojepa.config import ConfigError, load_config
from demojepa.encoder import VisionTransformer
from demojepa.encoder_io import load_encoder, load_vjepa2, save_vjepa2
from demojepa.vjepa import VJEPA, tube_masks
from demojepa.world_model import WorldModel, frame_causal_mask, integrate_states, latent_loss
from pipelines.actions import actions_from_states, apply_action

SMALL = {"encoder.img_size": 64, "encoder.embed_dim": 48, "encoder.depth": 2, "encoder.heads": 4,
         "world_model.dim": 48, "world_model.depth": 2, "world_model.heads": 4,
         "pretrain.predictor_dim": 32, "pretrain.predictor_depth": 1}


@pytest.fixture(scope="module")
def cfg():
    return load_config("tiny", SMALL)


def test_presets_load_and_match_the_paper_table():
    paper = load_config("paper")
    assert (paper.encoder.img_size, paper.encoder.patch_size, paper.encoder.tubelet) == (256, 16, 2)
    assert paper.stage0.frames == 8
    assert (paper.world_model.depth, paper.world_model.dim, paper.world_model.heads) == (24, 1024, 16)
    o = paper.stage0.optim
    assert (o.lr, o.warmup, o.weight_decay, o.unit, o.total) == (4.25e-4, 15, 0.04, "epochs", 315)
    assert load_config("tiny").name == "tiny" and load_config("base").name == "base"


@pytest.mark.parametrize("override, field", [({"encoder.dept": 3}, "encoder.dept"),
                                             ({"stage0.optim.lr": "fast"}, "stage0.optim.lr"),
                                             ({"encoder.depth": 2.5}, "encoder.depth"),
                                             ({"world_model.frame_causal": False}, "world_model")])
def test_config_errors_name_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config("tiny", override)
    with pytest.raises(ConfigError, match="neither a preset"):
        load_config("nonexistent-preset")


def test_world_model_is_frame_causal(cfg):
    torch.manual_seed(0)
    wm = WorldModel(cfg.world_model, cfg.encoder)
    for p in wm.parameters():  # the residual projection starts at zero; give it weights
        torch.nn.init.normal_(p, std=0.05)
    wm.eval()
    N = cfg.encoder.grid ** 2
    z, s, a = torch.randn(2, 4, N, 48), torch.rand(2, 4, 7), 0.01 * torch.randn(2, 4, 7)
    out = wm(z, s, a)
    assert out.shape == (2, 4, N, 48)
    z2, s2, a2 = z.clone(), s.clone(), a.clone()
    z2[:, 2:] += 3.0
    s2[:, 2:] += 1.0
    a2[:, 2:] += 1.0
    out2 = wm(z2, s2, a2)
    assert torch.allclose(out[:, :2], out2[:, :2], atol=1e-6)        # frames 0, 1 cannot see frames 2, 3
    assert not torch.allclose(out[:, 2:], out2[:, 2:], atol=1e-3)
    m = frame_causal_mask(3, 2)
    assert m[0, :2].all() and not m[0, 2:].any() and m[5].all()


def test_residual_world_model_starts_at_copy_last_unless_given_an_initial_std(cfg):
    """`world_model.residual`: the output projection starts at zero, so the untrained model predicts
    exactly the current frame (layer-normed); `residual_init_std` starts it near copy-last instead."""
    torch.manual_seed(0)
    N = cfg.encoder.grid ** 2
    z, s, a = torch.randn(2, 3, N, 48), torch.rand(2, 3, 7), 0.01 * torch.randn(2, 3, 7)
    copy = torch.nn.functional.layer_norm(z, (48,))
    assert torch.equal(WorldModel(cfg.world_model, cfg.encoder).eval()(z, s, a), copy)
    near = WorldModel(cfg.world_model.model_copy(update={"residual_init_std": 0.02}), cfg.encoder).eval()
    assert near.predictor_proj.weight.std().item() == pytest.approx(0.02, rel=0.15)
    out = near(z, s, a)
    assert not torch.allclose(out, copy, atol=1e-3) and (out - copy).abs().mean() < 0.5 * (copy - copy.roll(1, 1)).abs().mean()
    with pytest.raises(ConfigError, match="residual_init_std"):
        load_config("tiny", {"world_model.residual_init_std": -0.1})


def test_rollout_is_batched_and_integrates_states(cfg):
    torch.manual_seed(0)
    wm = WorldModel(cfg.world_model, cfg.encoder).eval()
    for p in wm.parameters():
        torch.nn.init.normal_(p, std=0.05)
    N = cfg.encoder.grid ** 2
    z0, s0 = torch.randn(N, 48), torch.tensor([0.5, 0.0, 1.0, 3.1, 0.1, -0.2, 0.0])
    acts = 0.02 * torch.randn(5, 3, 7)
    batched = wm.rollout(z0, s0, acts)
    assert batched.shape == (5, 3, N, 48)
    # the cached incremental rollout equals re-running the frame-causal forward on the growing sequence
    states = torch.cat([s0.expand(5, 1, 7), integrate_states(s0.expand(5, 7), acts[:, :2])], dim=1)
    seq = z0.expand(5, 1, N, 48)
    for h in range(3):
        seq = torch.cat([seq, wm(seq, states[:, :h + 1], acts[:, :h + 1])[:, -1:]], dim=1)
    assert torch.allclose(batched, seq[:, 1:], atol=1e-5)
    for b in range(5):
        assert torch.allclose(batched[b], wm.rollout(z0, s0, acts[b:b + 1])[0], atol=1e-5)
    # the states the rollout integrates are the ones pipelines.actions defines
    states = np.stack([s0.numpy().astype(np.float64)] * 4)
    for k in range(3):
        states[k + 1] = apply_action(states[k], acts[0, k].double().numpy())
    got = integrate_states(s0[None].double(), acts[:1].double())[0].numpy()
    assert np.allclose(got[:, :6], states[1:, :6], atol=1e-9)
    assert np.allclose(actions_from_states(states)[:3, :3], acts[0, :, :3].numpy(), atol=1e-6)


def test_tube_masks_cover_all_frames_and_leave_context(cfg):
    g = torch.Generator().manual_seed(0)
    ctx, tgt = tube_masks(3, 2, 4, cfg.pretrain, g)
    assert ctx.shape[0] == tgt.shape[0] == 3 and ctx.shape[1] > 0 and tgt.shape[1] > 0
    for c, t in zip(ctx, tgt):
        assert not set(c.tolist()) & set(t.tolist())
    # tube masking: a masked spatial position is masked in every time step (untruncated sample)
    ctx1, tgt1 = tube_masks(1, 2, 4, cfg.pretrain, g)
    spatial = {i % 16 for i in tgt1[0].tolist()}
    assert {i % 16 for i in tgt1[0].tolist() if i >= 16} == spatial


def test_vjepa_loss_trains_context_encoder_not_target(cfg):
    torch.manual_seed(0)
    model = VJEPA(cfg.encoder, cfg.pretrain)
    rgb = torch.randint(0, 255, (2, 4, 64, 64, 3), dtype=torch.uint8)
    loss, _ = model.loss({"rgb": rgb}, torch.Generator().manual_seed(0))
    loss.backward()
    assert all(p.grad is None for p in model.target_encoder.parameters())
    assert model.encoder.blocks[0].attn.qkv.weight.grad.abs().sum() > 0
    before = model.target_encoder.norm.weight.clone()
    with torch.no_grad():
        model.encoder.norm.weight.add_(1.0)
    model.update_target(0.0)
    assert torch.allclose(model.target_encoder.norm.weight, before + (1 - cfg.pretrain.ema[0]), atol=1e-6)


def test_vjepa2_layout_round_trips(cfg, tmp_path):
    torch.manual_seed(0)
    enc = VisionTransformer(cfg.encoder).eval()
    path = tmp_path / "vitt.pt"
    save_vjepa2(enc, path)
    raw = torch.load(path, weights_only=True)
    assert {"encoder", "target_encoder"} <= set(raw)
    assert all(k.startswith("module.backbone.") for k in raw["encoder"])
    loaded = load_vjepa2(path, img_size=64, heads=4)
    assert loaded.cfg == enc.cfg
    x = torch.randint(0, 255, (1, 2, 64, 64, 3), dtype=torch.uint8)
    assert torch.equal(enc.encode_frames(x), loaded.encode_frames(x))
    # through the generic loader too, and a clear error for a non-ViT file
    loaded2, info = load_encoder(path, hint=cfg.encoder)
    assert info["source"] == "vjepa2" and torch.equal(loaded2.encode_frames(x), enc.encode_frames(x))
    torch.save({"encoder": {"module.foo": torch.zeros(1)}}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="patch_embed"):
        load_vjepa2(tmp_path / "bad.pt", img_size=64)


def test_encoder_refuses_frames_of_another_size(cfg):
    enc = VisionTransformer(cfg.encoder)
    with pytest.raises(ValueError, match="expects 64x64"):
        enc.encode_frames(torch.zeros(1, 1, 128, 128, 3, dtype=torch.uint8))


def test_stacked_views_are_encoded_alone_and_side_by_side_in_channels(cfg):
    """A twin camera at full resolution: each 64-px view of a 128x64 frame is the one-view encoder's
    image, its tokens the first / second half of each latent token's channels; the world model and
    V-JEPA pretraining take such frames, and a one-view encoder names the setting they need."""
    torch.manual_seed(0)
    two = cfg.encoder.model_copy(update={"views": 2})
    enc2 = VisionTransformer(two).eval()
    enc1 = VisionTransformer(cfg.encoder).eval()
    enc1.load_state_dict(enc2.state_dict())
    rgb = torch.randint(0, 255, (2, 3, 128, 64, 3), dtype=torch.uint8)
    z = enc2.encode_frames(rgb)
    assert z.shape == (2, 3, 16, 2 * 48) and two.latent_dim == 96
    assert torch.allclose(z[..., :48], enc1.encode_frames(rgb[:, :, :64]), atol=1e-5)
    assert torch.allclose(z[..., 48:], enc1.encode_frames(rgb[:, :, 64:]), atol=1e-5)
    assert not torch.allclose(z[..., :48], z[..., 48:])
    wm = WorldModel(cfg.world_model, two)
    h = enc2.latents(rgb)
    out = wm(h, torch.zeros(2, 3, 7), torch.zeros(2, 3, 7))
    assert out.shape == h.shape
    loss, info = VJEPA(two, cfg.pretrain).loss({"rgb": torch.randint(0, 255, (2, 4, 128, 64, 3), dtype=torch.uint8)},
                                               torch.Generator().manual_seed(0))
    assert torch.isfinite(loss) and 0 < info["masked"] < 1
    with pytest.raises(ValueError, match="encoder.views=2"):
        enc1.encode_frames(rgb)


def test_view_weights_weigh_each_views_share_of_the_latent_losses(cfg):
    """`stage0.view_weights`: with two views side by side in the channels, the teacher-forcing and
    rollout losses weigh each view's channels (mean 1, as the energy does); equal weights are the
    plain mean; weight 0 on a view leaves its prediction without gradient."""
    torch.manual_seed(0)
    two = cfg.encoder.model_copy(update={"views": 2})
    wm = WorldModel(cfg.world_model, two)
    for p in wm.parameters():
        torch.nn.init.normal_(p, std=0.05)
    N, D = two.grid ** 2, two.latent_dim
    h = torch.nn.functional.layer_norm(torch.randn(2, 4, N, D), (D,))
    s, a = torch.rand(2, 4, 7), 0.01 * torch.randn(2, 4, 7)
    pred, target = torch.randn(2, 3, N, D), h[:, 1:]
    first, second = ((pred - target)[..., :48].abs().mean(), (pred - target)[..., 48:].abs().mean())
    assert torch.allclose(latent_loss(pred, target, "l1", view_weights=(1.0, 3.0)), (0.5 * first + 1.5 * second) / 2)
    assert torch.equal(latent_loss(pred, target, "l1", view_weights=(2.0, 2.0)), latent_loss(pred, target, "l1"))
    for kind in ("l1", "smooth_l1"):
        plain, weighted = wm.losses(h, s, a, 2, kind), wm.losses(h, s, a, 2, kind, view_weights=(1.0, 0.25))
        assert set(weighted) == {"tf", "rollout"} and not torch.allclose(plain["tf"], weighted["tf"])
    out = wm(h[:, :3], s[:, :3], a[:, :3]).detach().requires_grad_()
    latent_loss(out, h[:, 1:], "smooth_l1", view_weights=(1.0, 0.0)).backward()
    assert out.grad[..., 48:].abs().max() == 0 and out.grad[..., :48].abs().max() > 0


def test_rollout_loss_on_cached_frames_equals_rerunning_the_forward(cfg):
    """`losses` continues the rollout from the teacher-forced pass's frame 0 with key / value caches,
    one frame per step: its loss and every parameter's gradient are those of the definition, the
    frame-causal forward re-run on the growing sequence of its own predictions."""
    torch.manual_seed(0)
    wm = WorldModel(cfg.world_model, cfg.encoder)
    for p in wm.parameters():
        torch.nn.init.normal_(p, std=0.3)    # weights that make the context matter
    N, D = cfg.encoder.grid ** 2, cfg.encoder.latent_dim
    h = torch.nn.functional.layer_norm(torch.randn(3, 4, N, D), (D,))
    s, a = torch.rand(3, 4, 7), 0.01 * torch.randn(3, 4, 7)
    for R in (2, 3):
        parts = wm.losses(h, s, a, R)
        wm.zero_grad()
        (parts["tf"] + parts["rollout"]).backward()
        cached = {n: p.grad.clone() for n, p in wm.named_parameters() if p.grad is not None}
        seq = h[:, :1]
        for n in range(R):
            seq = torch.cat([seq, wm(seq, s[:, :n + 1], a[:, :n + 1])[:, -1:]], dim=1)
        tf = latent_loss(wm(h[:, :3], s[:, :3], a[:, :3]), h[:, 1:], "l1")
        rollout = latent_loss(seq[:, 1:], h[:, 1:R + 1], "l1")
        assert torch.allclose(parts["tf"], tf, atol=1e-6) and torch.allclose(parts["rollout"], rollout, atol=1e-6)
        wm.zero_grad()
        (tf + rollout).backward()
        grads = {n: p.grad for n, p in wm.named_parameters() if p.grad is not None}
        assert cached.keys() == grads.keys() and all(torch.allclose(cached[n], g, atol=1e-5, rtol=1e-4) for n, g in grads.items())
        assert sum(p.grad.abs().sum() for p in wm.parameters() if p.grad is not None) > 0


def test_rope3d_rotates_each_axis_pair_by_its_position():
    """rope3d against the rotation written out pair by pair: channels (2j, 2j + 1) of axis block i
    turn by pos_i * 10000^(-j / (d / 2)); leftover channels pass through; norms are kept, and the
    dot product of a rotated query and key depends only on their position difference."""
    from demojepa.layers import rope3d, rope_dims

    torch.manual_seed(0)
    B, heads, N, hd = 2, 3, 5, 32
    x = torch.randn(B, heads, N, hd)
    pos = torch.randint(-3, 9, (N, 3))
    d = rope_dims(hd)
    want = x.clone()
    for i in range(3):
        for j in range(d // 2):
            angle = pos[:, i].float() * 10000 ** (-j / (d / 2))
            a, b = x[..., i * d + 2 * j], x[..., i * d + 2 * j + 1]
            want[..., i * d + 2 * j] = a * angle.cos() - b * angle.sin()
            want[..., i * d + 2 * j + 1] = b * angle.cos() + a * angle.sin()
    got = rope3d(x, pos)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got.norm(dim=-1), x.norm(dim=-1), atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(rope3d(x, pos.expand(B, N, 3)), got)            # per-sample positions
    q, k = torch.randn(1, 1, 1, hd), torch.randn(1, 1, 1, hd)
    p, shift = torch.tensor([[1, 2, 3]]), torch.tensor([[4, -1, 2]])
    dot = (rope3d(q, p) * rope3d(k, p + shift)).sum()
    torch.testing.assert_close(dot, (rope3d(q, p + 5) * rope3d(k, p + 5 + shift)).sum(), atol=1e-4, rtol=1e-4)


def test_an_ensemble_plans_on_its_members_mean_prediction(cfg):
    """`MeanWorldModel.rollout` is the mean of its members' rollouts (one member: that member), and CEM
    runs on it as on one world model."""
    from demojepa.cem import CEMPlanner
    from demojepa.config import PlanConfig
    from demojepa.world_model import MeanWorldModel

    torch.manual_seed(0)
    a, b = (WorldModel(cfg.world_model, cfg.encoder).eval() for _ in range(2))
    for p in [*a.parameters(), *b.parameters()]:
        torch.nn.init.normal_(p, std=0.05)
    N = cfg.encoder.grid ** 2
    z0, s0, acts = torch.randn(N, 48), torch.tensor([0.5, 0.0, 1.0, 3.1, 0.1, -0.2, 0.0]), 0.02 * torch.randn(4, 2, 7)
    with torch.no_grad():
        ra, rb, mean = a.rollout(z0, s0, acts), b.rollout(z0, s0, acts), MeanWorldModel([a, b]).rollout(z0, s0, acts)
        assert not torch.allclose(ra, rb, atol=1e-3)
        assert torch.allclose(mean, (ra + rb) / 2, atol=1e-6)
        assert torch.allclose(MeanWorldModel([a]).rollout(z0, s0, acts), ra, atol=1e-6)
    plan = CEMPlanner(PlanConfig(samples=8, elites=2, iterations=2), MeanWorldModel([a, b])).plan(z0, s0, torch.randn(N, 48))
    assert plan.actions.shape == (2, 7) and len(plan.energies) == 2


def test_plan_bf16_rolls_out_under_autocast_close_to_float32(cfg):
    """`plan.bf16`: the planner's rollouts under bfloat16 autocast, returned in float32, within bf16's
    precision of the float32 ones (the energies CEM ranks). The autocast is forced here: on a CPU without
    bfloat16 kernels (`bf16_pays` False) the planner itself stays in float32."""
    from demojepa.cem import CEMPlanner, bf16_pays
    from demojepa.config import PlanConfig

    torch.manual_seed(0)
    wm = WorldModel(cfg.world_model, cfg.encoder).eval()
    for p in wm.parameters():
        torch.nn.init.normal_(p, std=0.05)
    N = cfg.encoder.grid ** 2
    z0, s0, acts, goal = torch.randn(N, 48), torch.zeros(7), 0.02 * torch.randn(16, 2, 7), torch.randn(N, 48)
    fp32, bf16 = (CEMPlanner(PlanConfig(bf16=flag), wm) for flag in (False, True))
    assert not fp32.bf16 and bf16.bf16 == bf16_pays("cpu")
    bf16.bf16 = True
    with torch.no_grad():
        exact, fast = fp32.final_latents(z0, s0, acts), bf16.final_latents(z0, s0, acts)
    assert fast.dtype == torch.float32 and not torch.equal(fast, exact)
    assert (fast - exact).abs().mean() < 0.02 * exact.abs().mean()
    e32, e16 = fp32.energies(z0, s0, goal, acts), bf16.energies(z0, s0, goal, acts)
    assert torch.allclose(e16, e32, rtol=0.02)


def test_plan_bf16_on_a_cpu_without_bf16_kernels_plans_in_float32_and_says_so(monkeypatch, capsys):
    """Where autocast would emulate bfloat16 (~10x slower, e.g. an AVX2-only CPU), `plan.bf16` leaves the
    planner in float32, and the CLI's config loading says so in one line (not a traceback, not silence)."""
    import demojepa.cem as cem
    from cli.common import model_config

    monkeypatch.setattr(cem, "bf16_pays", lambda device="cpu": False)
    cfg = model_config("tiny", ["plan.bf16=true"])
    assert cfg.plan.bf16 and "planner runs in float32" in capsys.readouterr().err
    assert not cem.CEMPlanner(cfg.plan, torch.nn.Identity()).bf16
    monkeypatch.setattr(cem, "bf16_pays", lambda device="cpu": True)
    assert cem.CEMPlanner(model_config("tiny", ["plan.bf16=true"]).plan, torch.nn.Identity()).bf16
    assert "float32" not in capsys.readouterr().err
