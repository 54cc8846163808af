"""Export of the project's own checkpoints during training (safetensors + JSON).

Lightning's ``.ckpt`` files (optimiser, schedule, loop state) are for resuming; what a
user keeps and what ``evaluate`` / ``predict`` / ``GraspDetector`` load are the
``best.safetensors`` / ``last.safetensors`` pairs written here through
:func:`fvitgrasp.models.checkpoint_io.save_checkpoint` (atomic, no pickled code). Only the
global-zero rank writes.

:class:`ExceptionCheckpoint` is the resume side's safety net: when a run dies or is
interrupted it writes Lightning's state to ``lightning/on_exception.ckpt``. (Lightning's own
``OnExceptionCheckpoint`` also makes every later ``fit`` silently resume from the newest
checkpoint, which would turn a fresh run in an old folder into a resumed one; here resuming
is only ever asked for, with ``--resume``.)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import Callback

from fvitgrasp.models.checkpoint_io import save_checkpoint

CHECKPOINT_FORMAT = "fvitgrasp-grasp-detector/1"


class ExportCheckpoints(Callback):
    """Writes ``last.safetensors`` after every validation and at the end of training, and
    ``best.safetensors`` whenever ``monitor`` improves (or at the end if it never ran).

    ``metadata`` (JSON-serialisable) is stored with every export, plus ``epoch``,
    ``global_step``, ``val_accuracy`` (the monitored value of the latest validation, or
    ``None``) and ``val_step`` (the step it was measured at).
    """

    def __init__(self, out_dir: str | Path, metadata: dict[str, Any], monitor: str = "val/accuracy"):
        self.out_dir = Path(out_dir)
        self.metadata = dict(metadata)
        self.monitor = monitor
        self.best_score: float | None = None
        self.best_step: int | None = None
        self.last_val: tuple[float | None, int | None] = (None, None)

    @property
    def best_path(self) -> Path:
        return self.out_dir / "best.safetensors"

    @property
    def last_path(self) -> Path:
        return self.out_dir / "last.safetensors"

    def _metadata(self, trainer: L.Trainer) -> dict[str, Any]:
        meta = dict(self.metadata)
        meta.update(
            format=CHECKPOINT_FORMAT,
            epoch=int(trainer.current_epoch),
            global_step=int(trainer.global_step),
            val_accuracy=self.last_val[0],
            val_step=self.last_val[1],
        )
        return meta

    def _export(self, trainer: L.Trainer, pl_module: L.LightningModule, path: Path) -> None:
        if trainer.is_global_zero:
            save_checkpoint(path, pl_module.model, self._metadata(trainer))

    def _score(self, trainer: L.Trainer) -> float | None:
        value = trainer.callback_metrics.get(self.monitor)
        return None if value is None else float(value)

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking:
            return
        score = self._score(trainer)
        self.last_val = (score, int(trainer.global_step))
        self._export(trainer, pl_module, self.last_path)
        if score is not None and (self.best_score is None or score > self.best_score):
            self.best_score = score
            self.best_step = int(trainer.global_step)
            self._export(trainer, pl_module, self.best_path)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._export(trainer, pl_module, self.last_path)
        if self.best_score is None:  # no validation ran: the last model is the best we know
            self._export(trainer, pl_module, self.best_path)

    def state_dict(self) -> dict[str, Any]:
        return {"best_score": self.best_score, "best_step": self.best_step,
                "last_val": list(self.last_val)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.best_score = state_dict.get("best_score")
        self.best_step = state_dict.get("best_step")
        self.last_val = tuple(state_dict.get("last_val", (None, None)))


class ExceptionCheckpoint(Callback):
    """Saves Lightning's full training state to ``path`` when ``fit`` raises (or Ctrl-C)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        trainer.save_checkpoint(str(self.path), weights_only=False)


class TrainingClock(Callback):
    """Logs ``time/train_s``: wall seconds of training so far (summed over resumed runs), at
    every logged step and validation, so learning curves can be drawn against time."""

    def __init__(self) -> None:
        self.elapsed = 0.0
        self._t0: float | None = None

    def _now(self) -> float:
        import time

        return self.elapsed + (time.perf_counter() - self._t0 if self._t0 is not None else 0.0)

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        import time

        self._t0 = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if (trainer.global_step % max(1, trainer.log_every_n_steps)) == 0:
            pl_module.log("time/train_s", self._now(), on_step=True, on_epoch=False)

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.sanity_checking:
            pl_module.log("time/train_s_at_val", self._now(), on_epoch=True)

    def state_dict(self) -> dict[str, Any]:
        return {"elapsed": self._now()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.elapsed = float(state_dict.get("elapsed", 0.0))


def atomic_checkpoint_io():
    """A Lightning ``CheckpointIO`` whose ``.ckpt`` files are written like every other file
    of the project: to a temporary file *beside* the target, fsync'd, then renamed. (Lightning's
    own writer stages the file elsewhere, and a kill during the move across file systems left
    a truncated ``last.ckpt``.)"""
    import io

    import torch
    from lightning.pytorch.plugins.io import TorchCheckpointIO

    from fvitgrasp.atomic import write_bytes_atomic

    class AtomicCheckpointIO(TorchCheckpointIO):
        def save_checkpoint(self, checkpoint, path, storage_options=None) -> None:
            buf = io.BytesIO()
            torch.save(checkpoint, buf)
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(path, buf.getvalue())

    return AtomicCheckpointIO()
