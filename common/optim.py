"""The update's small helpers, shared by every script and by the trajectory-KL loop (common.trajkl): the learning
rate's warm-up, one gradient step with the norm clipped, the log columns of those norms, a finite-loss check.
Imports nothing from the run infrastructure."""

import math

import numpy as np
import torch


def warmup_lr(base_lr, iteration, warmup_iterations):
    """Linear warm-up over the first `warmup_iterations` iterations (1-based), then constant."""
    return base_lr * min(1.0, iteration / warmup_iterations) if warmup_iterations > 0 else base_lr


def grad_step(optimizer, loss, max_grad_norm):
    """One optimiser step on `loss`, with the gradient norm clipped when max_grad_norm > 0.
    Returns the gradient's norm before clipping (a float), so that callers can log how often the clip binds."""
    optimizer.zero_grad()
    loss.backward()
    params = [p for group in optimizer.param_groups for p in group["params"]]
    norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm if max_grad_norm > 0 else float("inf"))
    optimizer.step()
    return norm.item()


def clip_stats(grad_norms, max_grad_norm):
    """Log columns from the policy steps' pre-clipping gradient norms: their median, and the fraction of
    steps whose gradient the clip shortened (0 when clipping is off or no step was taken)."""
    if not grad_norms:
        return {"grad_norm": float("nan"), "grad_clip_frac": 0.0}
    clipped = [n > max_grad_norm for n in grad_norms] if max_grad_norm > 0 else [False]
    return {"grad_norm": float(np.median(grad_norms)), "grad_clip_frac": float(np.mean(clipped))}


def check_finite(name, value):
    """Raise FloatingPointError if a loss is NaN or infinite; returns it as a float."""
    value = float(value.detach() if isinstance(value, torch.Tensor) else value)
    if not math.isfinite(value):
        raise FloatingPointError(f"{name} is {value}")
    return value
