"""Make the torch.optim.AdamW reference trajectory used by `train::adamw::tests`.

Three parameters: `w` [3, 4] and `late` [2, 3] (2-dim: decayed) and `b` [4] (1-dim: not decayed),
the split our AdamW makes (weight decay on parameters with >= 2 dimensions only), reproduced with
two torch param groups. `late` receives no gradient (its .grad stays None, so torch skips it and
creates no state) until step LATE, the way the offset head and the predictor first get gradients at
the first warm-up boundary. Gradients are zeroed with `zero_grad(set_to_none=False)`, the semantics
of our loop (a parameter that has had a gradient keeps a defined, zeroed one and is updated every
step after, with a zero gradient when the loss does not reach it: step ZERO_W gives `w` none). The
learning rate changes every step (linear warm-up then cosine). Everything is float64, so the
comparison tests the semantics (per-parameter step counts for bias correction, decay rule, skipping),
not float32 rounding.

Run from the project's .venv (pinned torch):

  .venv/bin/python src/train/testdata/make_adamw_fixture.py src/train/testdata/adamw_late_param.json
"""
import json
import math
import sys

import torch

STEPS, LATE, ZERO_W = 100, 50, 70
BETAS, EPS, WD = (0.9, 0.999), 1e-8, 0.04


def lr_at(t):
    base, warm = 2e-2, 10
    if t < warm:
        return base / 10 + (base - base / 10) * t / warm
    return 1e-6 + 0.5 * (base - 1e-6) * (1 + math.cos(math.pi * (t - warm) / (STEPS - warm)))


def main(out):
    g = torch.Generator().manual_seed(7)
    init = {
        "w": torch.randn(3, 4, generator=g, dtype=torch.float64),
        "b": torch.randn(4, generator=g, dtype=torch.float64),
        "late": torch.randn(2, 3, generator=g, dtype=torch.float64),
    }
    params = {k: torch.nn.Parameter(v.clone()) for k, v in init.items()}
    opt = torch.optim.AdamW(
        [
            {"params": [params["w"], params["late"]], "weight_decay": WD},
            {"params": [params["b"]], "weight_decay": 0.0},
        ],
        lr=lr_at(0),
        betas=BETAS,
        eps=EPS,
    )
    steps = []
    for t in range(STEPS):
        opt.zero_grad(set_to_none=False)
        grads = {}
        for k, p in params.items():
            if k == "late" and t < LATE:
                continue
            if k == "w" and t == ZERO_W:
                continue
            # Gradients of varying scale, so that the moments' bias corrections matter.
            scale = 0.1 + 2.0 * (t % 7) / 7
            grads[k] = torch.randn(p.shape, generator=g, dtype=torch.float64) * scale
        loss = sum((params[k] * gk).sum() for k, gk in grads.items())
        loss.backward()
        lr = lr_at(t)
        for group in opt.param_groups:
            group["lr"] = lr
        opt.step()
        steps.append(
            {
                "lr": lr,
                "grads": {k: v.flatten().tolist() for k, v in grads.items()},
                "params": {k: p.detach().flatten().tolist() for k, p in params.items()},
            }
        )
    fixture = {
        "generator": "src/train/testdata/make_adamw_fixture.py",
        "torch": torch.__version__,
        "betas": list(BETAS),
        "eps": EPS,
        "weight_decay": WD,
        "late_from_step": LATE,
        "init": {k: {"shape": list(v.shape), "values": v.flatten().tolist()} for k, v in init.items()},
        "steps": steps,
        "late_state_step": opt.state[params["late"]]["step"].item(),
        "w_state_step": opt.state[params["w"]]["step"].item(),
    }
    with open(out, "w") as f:
        json.dump(fixture, f)


if __name__ == "__main__":
    main(sys.argv[1])
