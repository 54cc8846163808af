"""Torch device names checked before any work starts, so a wrong one is a one-line error.

Light: torch is imported only when a name has to be checked against the machine.
"""

from __future__ import annotations

__all__ = ["check_device", "check_accelerator"]

_KINDS = ("cpu", "cuda", "mps", "xpu")


def check_device(name: str, option: str = "--device") -> str:
    """``name`` if it is a torch device this machine has (``cpu``, ``cuda``, ``cuda:1``, ...),
    else a ``ValueError`` saying what was given and what exists."""
    import torch

    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise ValueError(f"{option} {name!r} is not a torch device; use one of cpu, cuda, cuda:N, mps") from None
    if device.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise ValueError(f"{option} {name}: this machine has no CUDA GPU (torch sees none); use cpu")
        if device.index is not None and device.index >= n:
            raise ValueError(f"{option} {name}: this machine has {n} CUDA GPU(s), cuda:0..cuda:{n - 1}")
    elif device.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise ValueError(f"{option} {name}: MPS is not available on this machine; use cpu")
    elif device.type not in _KINDS:
        raise ValueError(f"{option} {name!r}: fvitgrasp runs on cpu, cuda or mps, not {device.type}")
    return name


def check_accelerator(name: str) -> str:
    """A Lightning accelerator name this machine can use (``auto``, ``cpu``, ``gpu``/``cuda``, ``mps``)."""
    known = ("auto", "cpu", "gpu", "cuda", "mps", "tpu")
    if name not in known:
        raise ValueError(f"--accelerator {name!r}: expected one of {', '.join(known)}")
    if name in ("gpu", "cuda"):
        check_device("cuda", f"--accelerator {name}:")
    elif name == "mps":
        check_device("mps", "--accelerator mps:")
    elif name == "tpu":
        raise ValueError("--accelerator tpu: fvitgrasp is not set up for TPUs; use cpu or gpu")
    return name
