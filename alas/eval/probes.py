"""Linear probes on the frozen ALAS encoders (the stage-1 acceptance test of the paper's protocol).

    python -m alas.eval.probes runs/<run>/model_<it>.pt [--steps 300 --num-envs 64 --device cpu]

1. Roll the checkpoint's own (deterministic) policy in its training env on held-out layouts and keep, for
   every world and step, the observation windows and the quantities of the NEXT control step.
2. Encode each window with the checkpoint's frozen encoders: ``z_self`` and ``z_env`` at the current (last)
   token, (M, 2h) and (M, C*K).
3. Fit ridge regressions (closed form, bias column, ``lam``) on the first ``train_frac`` of the worlds and
   report R^2 on the other worlds (held-out: different layouts and episodes):

   ==================  ==========  ===========================================================
   target              from        what
   ==================  ==========  ===========================================================
   root_height         z_self      pelvis height, m, at t+1
   root_velocity       z_self      pelvis linear velocity (current heading frame), m/s, at t+1
   joint_angles        z_self      the 69 hinge angles, rad, at t+1
   target_position     z_env       the skill's goal point minus the pelvis (heading frame), m, at t+1
   ==================  ==========  ===========================================================

   The baseline copies the current frame's value of the same quantity (a perfect copy of frame t scored
   against frame t+1). The issue's acceptance: probe R^2 >= 0.9 on held-out worlds and above the baseline.
   Two references, not part of the test: the same ridge probe on the stream's raw current observation frame
   (``x_self`` / ``x_env``, the window's last frame), i.e. what a linear read-out gets with no encoder at all; and
   on the probed quantity's own values over the window's T frames (``r2_field_window``), i.e. what its recent
   history alone gives a linear extrapolation: a latent that beats copying must keep about that much of the past.
   A diagnostic beside the test: ``r2_probe_current_frame``, the same probe fitted to the quantity at t, i.e. how
   much of the current state the latent holds at all (a latent below copying on t+1 either lost the state or
   cannot extrapolate it). And ``r2_decoder_current_frame`` (full ALAS only, when the stream has a decoder): R^2 of
   the stream's own decoder on the last token against the normalised current frame, for the probed field, on the
   held-out worlds with nothing fitted: whether the state is in the latent non-linearly where the linear probe
   misses it (normalised units, so a multi-dimensional field pools its dimensions with equal weight).
   And ``r2_both_latents`` (when both encoders exist): the same probe on ``[z_self, z_env]`` side by side, i.e. what
   the two streams hold together, as the fusion sees them. A quantity can need both: the goal seen from the pelvis at
   t+1 is where it is at t (the env stream) moved by the body's own motion (the self stream).

R^2 of a multi-dimensional target = 1 - sum of squared errors / sum of squares about the held-out mean
(all dimensions pooled, so high-variance dimensions weigh more).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field

import torch

from alas.envs.observations import SELF_FIELDS, env_fields, field_slices
from alas.models.alas_policy import STREAMS

RAW_FRAME = {"z_self": ("x_self", "self"), "z_env": ("x_env", "env")}  # latent -> (raw frame's name, its obs group)
REFERENCES = (
    ("r2_copy_current_frame", "R2 copy t"),
    ("r2_raw_frame", "R2 raw frame"),  # report key -> column label,
    ("r2_field_window", "R2 own window"),
    ("r2_probe_current_frame", "R2 probe of t"),  # in print order
    ("r2_decoder_current_frame", "R2 decoder of t"),
    ("r2_both_latents", "R2 both latents"),
)
DECODERS = {"z_self": ("self_decoder", "self_input"), "z_env": ("env_decoder", "env_input")}  # latent -> (decoder,
# the normalised encoder input it reconstructs); read only where that input is the probed group alone (STREAMS)

PROBES = {  # target -> (latent, observation group, field)
    "root_height": ("z_self", "self", "root_height"),
    "root_velocity": ("z_self", "self", "root_linvel"),
    "joint_angles": ("z_self", "self", "joint_pos"),
    "target_position": ("z_env", "env", "target_pos"),
}


@dataclass
class ProbeData:
    """Per kept transition (M rows): latents at t, the probed quantities at t (baseline) and at t+1 (targets)."""

    latents: dict[str, torch.Tensor]  # name -> (M, d); also x_self / x_env, the raw current frames (M, d_obs)
    now: dict[str, torch.Tensor]  # target -> (M, k)
    next: dict[str, torch.Tensor]  # target -> (M, k)
    world: torch.Tensor  # (M,) long, for the held-out split
    window: dict[str, torch.Tensor] = field(default_factory=dict)  # target -> (M, T * k): its values over the window
    decoded: dict[str, torch.Tensor] = field(default_factory=dict)  # target -> (M, k): the decoder's frame t
    decoded_target: dict[str, torch.Tensor] = field(default_factory=dict)  # target -> (M, k): normalised frame t


def ridge_fit(x: torch.Tensor, y: torch.Tensor, lam: float) -> torch.Tensor:
    """Weights (d + 1, k) of ``y ~ [x, 1] @ w`` minimising |y - [x, 1] w|^2 + lam |w[:-1]|^2 (float64)."""
    x1 = torch.cat([x, torch.ones_like(x[:, :1])], 1).double()
    reg = lam * torch.eye(x1.shape[1], dtype=torch.float64)
    reg[-1, -1] = 0.0  # the bias is not shrunk
    return torch.linalg.solve(x1.T @ x1 + reg, x1.T @ y.double())


def ridge_predict(w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return torch.cat([x, torch.ones_like(x[:, :1])], 1).double() @ w


def r2(pred: torch.Tensor, y: torch.Tensor) -> float:
    """Pooled R^2 of ``pred`` for ``y`` (M, k)."""
    y = y.double()
    sst = ((y - y.mean(0)) ** 2).sum()
    return float(1.0 - ((pred.double() - y) ** 2).sum() / sst.clamp_min(1e-12))


def collect(env, actor, steps: int, probed=None, tokens: str = "last") -> ProbeData:
    """Roll ``actor`` (deterministic) for ``steps`` control steps; keep transitions that did not end an episode.

    The latents are those of ``probed`` (default: ``actor``) on the same observations: an actor whose encoders
    hold other weights (e.g. the end of stage 1) is probed on the data of the policy that rolls. ``tokens``: "last"
    keeps each latent's current-frame token (M, d); "all" the window's T tokens flattened (M, T * d), i.e. all that
    the fusion reads."""
    if tokens not in ("last", "all"):
        raise ValueError(f"tokens must be 'last' or 'all', got {tokens!r}")
    probed = actor if probed is None else probed
    s_slices = field_slices(SELF_FIELDS)
    e_slices = field_slices(env_fields(env.num_wp, env.grid))
    pick = {"self": s_slices, "env": e_slices}
    lat = {k: [] for z, (x, _) in RAW_FRAME.items() for k in (z, x)}
    now, nxt, win, worlds = {k: [] for k in PROBES}, {k: [] for k in PROBES}, {k: [] for k in PROBES}, []
    dec, dec_y = {k: [] for k in PROBES}, {k: [] for k in PROBES}
    routing = STREAMS.get(getattr(probed, "branches", None), {})
    # target -> (decoder, its latent, the input it reconstructs, the field's slice of that input)
    decoders = {
        t: (getattr(probed, DECODERS[z][0]), z, DECODERS[z][1], pick[g][f])
        for t, (z, g, f) in PROBES.items()
        if routing.get(DECODERS[z][1]) == (g,) and hasattr(probed, DECODERS[z][0])
    }
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(steps):
            hist = {t: obs[g][:, :, pick[g][f]] for t, (_, g, f) in PROBES.items()}  # (N, T, k) over the window
            raw = {x: obs[g][:, -1] for x, g in RAW_FRAME.values()}  # (N, d_obs) each
            action = actor(obs)
            if probed is not actor:
                probed(obs)
            enc = probed.last_features  # the latents of that same forward pass
            obs, _, dones, _ = env.step(action)
            keep = ~dones.bool()  # after a reset the next frame belongs to another episode
            for k in RAW_FRAME:
                if k in enc:
                    lat[k].append((enc[k][:, -1] if tokens == "last" else enc[k].flatten(1))[keep].cpu())
            for k, x in raw.items():
                lat[k].append(x[keep].cpu())
            for t, (decoder, z, inp, sl) in decoders.items():
                dec[t].append(decoder(enc[z][:, -1:])[:, 0, sl][keep].cpu())  # per-token decoder
                dec_y[t].append(enc[inp][:, -1, sl][keep].cpu())
            for t, (_, g, f) in PROBES.items():
                now[t].append(hist[t][:, -1][keep].cpu())
                win[t].append(hist[t].flatten(1)[keep].cpu())
                nxt[t].append(obs[g][:, -1, pick[g][f]][keep].cpu())
            worlds.append(torch.arange(env.num_envs, device=dones.device)[keep].cpu())
    cat = lambda d: {k: torch.cat(v) for k, v in d.items() if v}  # noqa: E731
    return ProbeData(cat(lat), cat(now), cat(nxt), torch.cat(worlds), cat(win), cat(dec), cat(dec_y))


def _fit_r2(x: torch.Tensor, y: torch.Tensor, train: torch.Tensor, lam: float) -> float:
    """Held-out R^2 of a ridge probe ``y ~ x`` fitted on the ``train`` rows (x standardised with their statistics)."""
    x = x.float()
    mu, sd = x[train].mean(0), x[train].std(0).clamp_min(1e-6)
    xs = (x - mu) / sd
    return r2(ridge_predict(ridge_fit(xs[train], y[train], lam), xs[~train]), y[~train])


def probe(data: ProbeData, train_frac: float = 0.75, lam: float = 1e-3) -> dict[str, dict]:
    """R^2 of every probe and of its copy-the-current-frame baseline on the held-out worlds."""
    n_worlds = int(data.world.max()) + 1
    train = data.world < max(1, int(train_frac * n_worlds))
    if train.all() or not train.any():
        raise ValueError(f"probe split: need worlds on both sides (have {n_worlds}, train_frac={train_frac})")
    out = {}
    both = (
        torch.cat([data.latents["z_self"], data.latents["z_env"]], 1)  # (M, d_self + d_env)
        if "z_self" in data.latents and "z_env" in data.latents
        else None
    )
    for t, (z, _, _) in PROBES.items():
        if z not in data.latents:  # ablations without that encoder
            continue
        y = data.next[t].float()
        out[t] = {
            "latent": z,
            "r2_probe": _fit_r2(data.latents[z], y, train, lam),
            "r2_probe_current_frame": _fit_r2(data.latents[z], data.now[t].float(), train, lam),
            "r2_copy_current_frame": r2(data.now[t][~train], y[~train]),
            "train_rows": int(train.sum()),
            "test_rows": int((~train).sum()),
        }
        raw = RAW_FRAME[z][0]
        if raw in data.latents:
            out[t]["r2_raw_frame"] = _fit_r2(data.latents[raw], y, train, lam)
        if t in data.window:
            out[t]["r2_field_window"] = _fit_r2(data.window[t], y, train, lam)
        if both is not None:
            out[t]["r2_both_latents"] = _fit_r2(both, y, train, lam)
        if t in data.decoded:
            out[t]["r2_decoder_current_frame"] = r2(data.decoded[t][~train], data.decoded_target[t][~train])
        out[t]["accepted"] = out[t]["r2_probe"] >= 0.9 and out[t]["r2_probe"] > out[t]["r2_copy_current_frame"]
    return out


def stage1_encoders(actor, checkpoint: str, device: str):
    """A copy of ``actor`` whose encoders hold the checkpoint's stage-1 weights (``stages.reference``).

    Raises SystemExit naming the checkpoint when it has none (a run still in stage 1, or a model without stages). The
    observation normalisers are the checkpoint's: frozen from stage 2 on (``stages.freeze_normalizers``), i.e. those
    the stage-1 encoders were trained with."""
    import copy

    from alas.algos.checkpoint import load_checkpoint

    ref = (load_checkpoint(checkpoint, map_location=device).get("stages") or {}).get("reference") or {}
    if not ref:
        raise SystemExit(f"{checkpoint}: no stage-1 reference weights (the run has not left stage 1)")
    probed = copy.deepcopy(actor)
    for key, enc in probed.encoders().items():
        res = enc.load_state_dict(ref.get(key, {}), strict=False)  # the reference holds parameters, not buffers
        missing = set(res.missing_keys) & {n for n, _ in enc.named_parameters()}
        if missing or res.unexpected_keys:
            raise SystemExit(
                f"{checkpoint}: stage-1 reference of the {key} encoder does not fit it (missing "
                f"{sorted(missing)}, unexpected {res.unexpected_keys})"
            )
    return probed


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="training checkpoint (model_<it>.pt) of an ALAS model")
    p.add_argument("--steps", type=int, default=300, help="control steps rolled per world")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--device", default="auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lam", type=float, default=1e-3, help="ridge penalty on standardised latents")
    p.add_argument(
        "--encoders",
        choices=("current", "stage1"),
        default="current",
        help="current: the checkpoint's encoders; stage1: the weights saved at the end of stage 1 (the "
        "checkpoint's stage reference theta*, the stage-1 acceptance test from any later checkpoint)",
    )
    p.add_argument(
        "--tokens",
        choices=("last", "all"),
        default="last",
        help="last: probe each latent's current-frame token; all: the window's T tokens, flattened",
    )
    p.add_argument("--out", default=None, help="write the report as JSON here")
    a = p.parse_args(argv)

    from omegaconf import OmegaConf

    from alas.envs import make_env
    from alas.eval.run import inspect_policy, load_policy
    from alas.runinfo import resolve_device

    device = resolve_device(a.device)
    src = inspect_policy(a.checkpoint)
    if src.kind != "checkpoint":
        raise SystemExit(f"{a.checkpoint}: probes need a training checkpoint (the encoders), not an export")
    cfg = OmegaConf.create(src.config)
    env = make_env(cfg, a.num_envs, device, a.seed, held_out=True)
    actor = load_policy(src, env.get_observations(), env.num_actions, device, where=f"task {cfg.task.name}")
    if not hasattr(actor, "encoders"):
        raise SystemExit(f"{a.checkpoint}: model {src.model!r} has no ALAS encoders to probe")
    probed = actor
    if a.encoders == "stage1":
        probed = stage1_encoders(actor, a.checkpoint, device)
    report = probe(collect(env, actor, a.steps, probed, a.tokens), lam=a.lam)
    print(
        f"linear probes on {a.checkpoint}, {a.encoders} encoders, {a.tokens} tokens ({cfg.task.name}, "
        f"{a.num_envs} worlds x {a.steps} steps, held-out worlds):"
    )
    print(
        f"{'target':<18}{'latent':<8}{'R2 probe':>10}"
        + "".join(f"{lab:>{len(lab) + 2}}" for _, lab in REFERENCES)
        + "  accepted"
    )
    for t, r in report.items():
        print(
            f"{t:<18}{r['latent']:<8}{r['r2_probe']:>10.3f}"
            + "".join(f"{r.get(k, float('nan')):>{len(lab) + 2}.3f}" for k, lab in REFERENCES)
            + f"  {r['accepted']}"
        )
    if a.out:
        with open(a.out, "w") as f:
            json.dump(
                {
                    "checkpoint": a.checkpoint,
                    "encoders": a.encoders,
                    "tokens": a.tokens,
                    "steps": a.steps,
                    "num_envs": a.num_envs,
                    "probes": report,
                },
                f,
                indent=2,
            )


if __name__ == "__main__":
    main()
