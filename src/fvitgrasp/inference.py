"""``GraspDetector``: one RGB image in, a grasp rectangle in that image's pixels out.

The detector applies exactly the evaluation-time input map of training
(:func:`fvitgrasp.models.encoding.input_affine`: a square centre crop of the checkpoint's
``crop_size``, clipped to the image's short side, resized to the model's ``img_size``; for a
zoom model the same crop about a given point),
runs the network, decodes the head's output (:func:`~fvitgrasp.models.encoding.decode_outputs`)
and carries the rectangle back through the inverse of that map. So a prediction can be drawn
on, or compared with labels of, the image that was passed in.

Two stages (a *refiner*): a zoom model (trained with ``--crop-centre grasp``) sees a crop of
the scene about the first stage's predicted centre, at a finer scale, and its rectangle
replaces the first stage's. The first stage finds the object in the whole image; the second
places the jaws, whose few pixels across decide the rectangle metric. The shipped
``drake-bin`` comes with its zoom model ``drake-bin-zoom`` (see docs/drake-bin.md).

Example::

    det = GraspDetector.from_checkpoint("runs/s/best.safetensors")
    rects = det.predict(rgb)        # GraspRects with one row (cx, cy, theta, w, h)
    det = GraspDetector.from_checkpoint("runs/s/best.safetensors", refiner="runs/zoom/best.safetensors")
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from fvitgrasp.data.augment import CROP_CENTRES
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.models.encoding import decode_outputs, input_affine, warp_to_tensor


MIN_IMAGE_SIDE = 16


def _on_image(centre, image: np.ndarray) -> tuple[float, float]:
    """``centre`` (x, y) moved onto ``image``: a crop about a centre off the image would be
    black, which no zoom model trained on."""
    H, W = image.shape[:2]
    return float(np.clip(centre[0], 0, W - 1)), float(np.clip(centre[1], 0, H - 1))


def check_rgb(image: Any, name: str = "image") -> np.ndarray:
    """``image`` as an ``(H, W, 3)`` uint8 array, or a ``ValueError`` saying what is wrong."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array (H, W, 3) uint8, found {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(
            f"{name} must be uint8 RGB (H, W, 3), found dtype {image.dtype}; "
            "convert float images with (img * 255).clip(0, 255).astype(np.uint8)"
        )
    if image.ndim != 3:
        raise ValueError(f"{name} must have 3 dimensions (H, W, 3), found shape {image.shape}")
    if image.shape[2] != 3:
        raise ValueError(
            f"{name} must have 3 colour channels (RGB) in the last axis, found shape {image.shape}"
        )
    if image.shape[0] < MIN_IMAGE_SIDE or image.shape[1] < MIN_IMAGE_SIDE:
        raise ValueError(f"{name} is {image.shape[1]}x{image.shape[0]} pixels; a grasp needs an image "
                         f"of at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE}")
    return image


DTYPES = ("fp32", "bf16", "auto")
TORCH_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bf16 natively (a CUDA GPU that supports it; a CPU with
    AVX512-BF16 or AMX, as oneDNN reports): where bf16 is faster than fp32, not emulated."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return False


def resolve_dtype(dtype: str, device: torch.device) -> str:
    """``"fp32"`` or ``"bf16"`` for ``dtype`` (one of :data:`DTYPES`) on ``device``."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, found {dtype!r}")
    if dtype == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return dtype


ACCELERATIONS = ("fast", "compile", "onnxruntime", "onnxruntime-int8", "auto")


def auto_backends(device: torch.device, int8: bool = False) -> tuple[str, ...]:
    """The backends :meth:`GraspDetector.accelerate` times for ``"auto"`` on ``device``
    (with ``int8``, on a CPU, also ONNX Runtime with int8 linears).

    ``torch.compile`` only where it can win: a GPU, or a CPU with native bf16 or AVX-512.
    On an AVX2-only 2-core CPU (AMD EPYC) it took 77-127 s to compile the shipped zoom stage,
    which then ran 41 ms per image against ONNX Runtime's 36 ms (the fast copy: 56 ms;
    docs/models.md), so there it is not tried."""
    names = ["fast", "onnxruntime"]
    if int8 and device.type == "cpu":
        names.append("onnxruntime-int8")
    if device.type != "cpu" or native_bf16(device) or torch.backends.cpu.get_cpu_capability().startswith("AVX512"):
        names.append("compile")
    return tuple(names)


@torch.no_grad()
def _median_ms(forward, example: torch.Tensor, rounds: int) -> float:
    for _ in range(3):
        forward(example)
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        out = forward(example)
        if example.device.type == "cuda":
            torch.cuda.synchronize(example.device)
        times.append(time.perf_counter() - t0)
        del out
    return float(np.median(times) * 1e3)


class GraspDetector:
    """A trained grasp model plus the input geometry it was trained with.

    ``head_type``, ``img_size`` (model input side, pixels) and ``crop_size`` (scene crop
    side, pixels) come from the checkpoint; ``device`` is any torch device string.

    With ``fast`` (the default) inference runs on an eval-only copy from
    :func:`fvitgrasp.models.fast.optimize_for_inference` (BatchNorm folded into the
    convolutions, the deformable convolution as an exact gather, channels-last), float32:
    the same outputs to about 1e-7, about a quarter less time per image on this project's
    CPU. ``model`` stays the trainable original.

    With ``compile`` that copy is also compiled by ``torch.compile`` (frozen weights,
    :func:`fvitgrasp.models.fast.compile_for_inference`) for one image at a time, here and
    now: 15-35 s once per process on this project's 2-core CPU (less with Inductor's disk
    cache warm), then about 1.5x faster per image (the shipped ``drake-bin``: forward ~12
    instead of ~20 ms here), with the same outputs to ~1e-7. Meant for
    a process that predicts many images one by one (a station's episodes). Where it cannot
    compile (no C++ compiler), it warns and runs the uncompiled copy; ``backend`` says
    which runs (``"eager"``, ``"fast"`` or ``"compile"``) and ``setup_s`` how long the
    compilation took.

    ``dtype`` is the fast copy's arithmetic: ``"fp32"`` (default), ``"bf16"`` (weights cast
    once; on a CPU with native bf16, AVX512-BF16 / AMX, the shipped ``drake-bin`` compiled
    takes ~8 instead of ~11 ms per forward here, with the same rectangle-metric result on
    its held-out set, see docs/models.md) or ``"auto"`` (bf16 where the device computes it
    natively, :func:`native_bf16`, else fp32). ``fast=False`` runs the faithful model in
    fp32 (``"auto"`` then means fp32; ``"bf16"`` is refused).

    ``refiner`` is a second, zoom detector (its checkpoint's ``crop_centre`` is ``"grasp"``):
    :meth:`predict_batch` then returns its rectangle, predicted on a crop about this
    detector's predicted centre (:meth:`predict_about`). A zoom detector on its own has no
    centre to crop about, so its :meth:`predict_batch` is refused.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        head_type: str,
        img_size: int,
        crop_size: int | None = None,
        device: str | torch.device = "cpu",
        metadata: dict[str, Any] | None = None,
        fast: bool = True,
        compile: bool = False,
        dtype: str = "fp32",
        refiner: "GraspDetector | None" = None,
    ) -> None:
        from fvitgrasp.models.fast import optimize_for_inference

        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.head_type = head_type
        self.img_size = int(img_size)
        self.crop_size = None if crop_size is None else int(crop_size)
        self.metadata = dict(metadata or {})
        self.crop_centre = str(self.metadata.get("crop_centre", "image"))
        if self.crop_centre not in CROP_CENTRES:
            raise ValueError(f"crop_centre must be one of {CROP_CENTRES}, found {self.crop_centre!r}")
        if refiner is not None and (not isinstance(refiner, GraspDetector) or refiner.crop_centre != "grasp"):
            raise ValueError("refiner must be a zoom GraspDetector (a checkpoint trained with "
                             "--crop-centre grasp)")
        if refiner is not None and self.crop_centre == "grasp":
            raise ValueError("a zoom detector cannot have a refiner: it is one itself")
        self.refiner = refiner
        self.fast = bool(fast or compile)
        if not self.fast and dtype == "bf16":
            raise ValueError("dtype 'bf16' runs on the fast copy; it needs fast=True (the faithful model is fp32)")
        self.dtype = resolve_dtype(dtype, self.device) if self.fast else "fp32"
        self._torch_dtype = TORCH_DTYPES[self.dtype]
        self._forward = optimize_for_inference(self.model, self._torch_dtype) if self.fast else self.model
        self.backend = "fast" if self.fast else "eager"
        self.setup_s = 0.0
        self.backend_ms: dict[str, float | str] = {}  # what accelerate("auto") measured (ms) or why not
        if compile:
            t0 = time.perf_counter()
            self._compile()
            self.setup_s = time.perf_counter() - t0
        if refiner is not None:
            self.setup_s += refiner.setup_s

    @property
    def is_zoom(self) -> bool:
        """Whether this detector is a zoom model (crops about a given centre)."""
        return self.crop_centre == "grasp"

    def _example(self) -> torch.Tensor:
        # made as predict_batch makes its inputs (same strides), so a compiled graph's
        # guards hold and nothing compiles again on the first real image
        blank = np.zeros((self.img_size, self.img_size, 3), dtype=np.uint8)
        return warp_to_tensor([blank], [np.eye(3)], self.img_size).to(self.device)

    def _make_forward(self, backend: str, example: torch.Tensor):
        """The forward of ``backend`` (one of :data:`ACCELERATIONS` but ``auto``) for this
        detector's model and dtype, ready for ``example``'s shape; ``RuntimeError`` when it
        cannot run here."""
        from fvitgrasp.models.fast import compile_for_inference, onnxruntime_for_inference, optimize_for_inference

        if backend == "fast":
            return optimize_for_inference(self.model, self._torch_dtype)
        if backend == "compile":
            return compile_for_inference(self.model, example, self._torch_dtype)
        return onnxruntime_for_inference(self.model, example, cuda=self.device.type == "cuda",
                                         int8=backend == "onnxruntime-int8")

    def _compile(self) -> None:
        import warnings

        try:
            self._forward = self._make_forward("compile", self._example())
            self.backend = "compile"
        except RuntimeError as exc:
            warnings.warn(f"GraspDetector: {exc}; running the uncompiled fast model instead", stacklevel=3)

    def accelerate(self, backend: str = "auto", rounds: int = 10, int8: bool = False) -> str:
        """Run this detector (and its refiner) on ``backend`` from now on, and return it.

        ``"fast"``: the fast torch copy (the default after loading); ``"compile"``: that copy
        compiled by ``torch.compile`` (15-130 s once on a 2-core CPU); ``"onnxruntime"``: it
        exported to ONNX and run by ONNX Runtime, float32 (a few seconds to export);
        ``"onnxruntime-int8"``: the same with the linears' weights in int8 (dynamic
        quantization; on the shipped zoom stage the same rectangle-metric result as float32
        on 140 held-out scenes, centres within 0.7 px; docs/models.md);
        ``"auto"``: each of :func:`auto_backends` (with ``int8``: int8 among them) is built and timed on one image
        (``rounds`` forwards after 3 untimed ones, median), and the fastest is kept. What
        was measured is left in :attr:`backend_ms` (ms, or why a backend could not run).
        Which wins depends on the CPU: the shipped zoom stage ran 36 ms on ONNX Runtime,
        41 ms compiled and 56 ms fast on an AVX2-only 2-core AMD EPYC, while on a 2-core
        Intel CPU with AMX the compiled bf16 copy took ~9 ms, half ONNX Runtime's time
        (docs/models.md). ONNX Runtime computes in float32 (or int8) whatever ``dtype``
        was asked: :attr:`dtype` then says ``"fp32"`` (``"int8"``). A named backend that cannot run raises
        ``RuntimeError`` saying why; ``"auto"`` skips it."""
        if backend not in ACCELERATIONS:
            raise ValueError(f"backend must be one of {', '.join(ACCELERATIONS)}, found {backend!r}")
        if not self.fast:
            raise ValueError("accelerate runs the fast copy: load the detector with fast=True")
        if rounds < 1:
            raise ValueError(f"rounds must be >= 1, found {rounds}")
        t0 = time.perf_counter()
        example = self._example()
        names = auto_backends(self.device, int8) if backend == "auto" else (backend,)
        built, measured = {}, {}
        for name in names:
            try:
                built[name] = self._make_forward(name, example)
            except RuntimeError as exc:
                if backend != "auto":
                    raise
                measured[name] = f"unavailable: {exc}"
                continue
            if len(names) > 1:
                measured[name] = round(_median_ms(built[name], example, rounds), 2)
        if not built:
            raise RuntimeError(f"no backend of {names} runs here: {measured}")
        timed = {k: v for k, v in measured.items() if isinstance(v, float)}
        best = min(timed, key=timed.get) if timed else next(iter(built))
        self._forward, self.backend, self.backend_ms = built[best], best, measured
        torch_dtype = next(k for k, v in TORCH_DTYPES.items() if v == self._torch_dtype)
        self.dtype = {"onnxruntime": "fp32", "onnxruntime-int8": "int8"}.get(best, torch_dtype)
        self.setup_s += time.perf_counter() - t0
        if self.refiner is not None:
            self.refiner.accelerate(backend, rounds, int8)
            self.setup_s += self.refiner.setup_s
        return best

    @classmethod
    def from_pretrained(cls, name: str, device: str | torch.device = "cpu", fast: bool = True,
                        compile: bool | str = False, dtype: str = "fp32",
                        refiner: str | Path | None = "auto") -> "GraspDetector":
        """A checkpoint shipped in the package, by name (``"drake-bin"``; see
        :mod:`fvitgrasp.pretrained`), with its shipped zoom refiner (``refiner="auto"``) or
        another one, or none (``None`` / ``"none"``). An unknown name lists the known ones."""
        from fvitgrasp.pretrained import pretrained_path

        return cls.from_checkpoint(pretrained_path(name), device, fast, compile, dtype, refiner)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu",
                        fast: bool = True, compile: bool | str = False, dtype: str = "fp32",
                        refiner: str | Path | None = "auto") -> "GraspDetector":
        """Load a checkpoint written by training (or by
        :func:`fvitgrasp.models.checkpoint_io.save_checkpoint`), or a shipped one by name.

        ``refiner``: a zoom checkpoint (path or shipped name) to refine this one's
        predictions, ``None`` or ``"none"`` for none, or ``"auto"``: the shipped refiner of
        a shipped checkpoint (:data:`fvitgrasp.pretrained.REFINERS`), none for any other
        (:func:`fvitgrasp.pretrained.resolve_refiner`).
        A checkpoint without a recorded ``crop_size`` is fed the largest centred square.
        ``compile="zoom"`` compiles the zoom stage only (the first stage runs uncompiled):
        for a caller that gives :meth:`predict` the object's centre, which never runs the
        first stage, about half the compile time.
        """
        from fvitgrasp.pretrained import resolve_checkpoint, resolve_refiner

        if compile not in (True, False, "zoom"):
            raise ValueError(f"compile must be True, False or 'zoom' (the zoom stage only), found {compile!r}")
        first_path = resolve_checkpoint(path)
        refiner = resolve_refiner(path, refiner)
        if not first_path.exists():  # before a refiner loads (and perhaps compiles) for nothing
            raise FileNotFoundError(f"checkpoint {first_path} does not exist")
        zoom = None
        if refiner is not None:
            try:
                zoom = cls._load(resolve_checkpoint(refiner), device, fast, bool(compile), dtype, None)
            except (ValueError, FileNotFoundError) as exc:
                raise type(exc)(f"refiner {refiner}: {exc}") from None
            if not zoom.is_zoom:
                raise ValueError(f"refiner {refiner}: not a zoom checkpoint (trained with crop_centre "
                                 f"{zoom.crop_centre!r}; a refiner is trained with --crop-centre grasp)")
        detector = cls._load(first_path, device, fast, compile is True, dtype, zoom)
        if compile == "zoom" and zoom is None:  # then the checkpoint itself must be the zoom stage
            if not detector.is_zoom:
                raise ValueError(f"compile='zoom': {first_path} has no zoom stage (no refiner, and it is "
                                 "not a zoom checkpoint); use compile=True")
            t0 = time.perf_counter()
            detector._compile()
            detector.setup_s += time.perf_counter() - t0
        return detector

    @classmethod
    def _load(cls, path: Path, device, fast: bool, compile: bool, dtype: str,
              refiner: "GraspDetector | None") -> "GraspDetector":
        from fvitgrasp.models.checkpoint_io import load_checkpoint

        if not path.exists():
            raise FileNotFoundError(f"checkpoint {path} does not exist")
        model, metadata = load_checkpoint(path, map_location="cpu")
        config = model.config
        head_type = metadata.get("head_type", getattr(config, "head_type", None))
        img_size = metadata.get("img_size", getattr(config, "img_size", None))
        if head_type is None or img_size is None:
            raise ValueError(f"checkpoint {path}: cannot tell head_type / img_size from its config")
        if isinstance(img_size, (list, tuple)):
            if len(set(img_size)) != 1:
                raise ValueError(f"checkpoint {path}: non-square img_size {img_size} not supported")
            img_size = img_size[0]
        return cls(model, head_type, int(img_size), metadata.get("crop_size"), device, metadata, fast, compile,
                   dtype, refiner)

    def input_map(self, image_size: tuple[int, int], centre: tuple[float, float] | None = None) -> np.ndarray:
        """(3, 3) map of pixels of an image of ``(W, H)`` -> model-input pixels (a zoom
        detector's crop about ``centre``, image pixels)."""
        if self.is_zoom and centre is None:
            raise ValueError("a zoom detector crops about a centre: give centre=(x, y)")
        if not self.is_zoom and centre is not None:
            raise ValueError("this detector sees the image's centre crop; only a zoom detector takes a centre")
        crop = self.crop_size if self.crop_size is not None else min(image_size)
        return input_affine(image_size, self.img_size, crop, centre if self.is_zoom else None)

    @torch.no_grad()  # not inference_mode: the compiled graph was made under no_grad, and
    # inference_mode fails its guards (a slower second compile, 17 instead of 12 ms per image)
    def _run(self, images: list[np.ndarray], centres, batch_size: int) -> list[GraspRects]:
        results: list[GraspRects] = []
        size = (self.img_size, self.img_size)
        for start in range(0, len(images), batch_size):
            chunk = images[start:start + batch_size]
            maps = [self.input_map((img.shape[1], img.shape[0]), None if centres is None else centres[start + j])
                    for j, img in enumerate(chunk)]
            x = warp_to_tensor(chunk, maps, self.img_size).to(self.device)
            out = self._forward(x).float().cpu().numpy()
            pred = decode_outputs(out, self.head_type, size)
            for j, A in enumerate(maps):
                results.append(pred[[j]].transformed(np.linalg.inv(A)))
        return results

    @staticmethod
    def _checked(images: Sequence[np.ndarray], batch_size: int) -> list[np.ndarray]:
        if isinstance(images, np.ndarray):
            raise ValueError("predict_batch takes a list of (H, W, 3) uint8 images; use predict() for one")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, found {batch_size}")
        return [check_rgb(img, f"images[{i}]") for i, img in enumerate(images)]

    def predict_batch(self, images: Sequence[np.ndarray], batch_size: int = 16) -> list[GraspRects]:
        """One :class:`GraspRects` (one row) per image, each in its own image's pixels.

        Images may differ in size; they are run ``batch_size`` at a time. With a refiner,
        each rectangle is the refiner's, predicted about this detector's centre.
        """
        if self.is_zoom:
            raise ValueError("this is a zoom detector (trained with --crop-centre grasp): it refines "
                             "another detector's prediction (`fvitgrasp evaluate FIRST --refiner ZOOM`; "
                             "in Python GraspDetector.from_checkpoint(FIRST, refiner=ZOOM)) or predicts "
                             "about given centres (predict_about)")
        checked = self._checked(images, batch_size)
        coarse = self._run(checked, None, batch_size)
        if self.refiner is None:
            return coarse
        centres = [_on_image(r.centers[0], img) for r, img in zip(coarse, checked)]
        return self.refiner.predict_about(checked, centres, batch_size)

    def predict_about(self, images: Sequence[np.ndarray], centres: Sequence[tuple[float, float]],
                      batch_size: int = 16) -> list[GraspRects]:
        """A zoom detector's rectangles, one per image, each predicted on the crop about its
        ``centres`` entry (image pixels), in the image's own pixels."""
        if not self.is_zoom:
            raise ValueError("predict_about is for a zoom detector (crop_centre 'grasp'); this one sees "
                             "the whole image: use predict_batch")
        checked = self._checked(images, batch_size)
        if len(centres) != len(checked):
            raise ValueError(f"predict_about: {len(checked)} images but {len(centres)} centres")
        return self._run(checked, [(float(x), float(y)) for x, y in centres], batch_size)

    @property
    def zooms(self) -> bool:
        """Whether :meth:`predict` takes a ``centre``: a zoom detector, or one with a refiner."""
        return self.zoom_stage is not None

    @property
    def zoom_stage(self) -> "GraspDetector | None":
        """The stage :meth:`predict` runs about a given ``centre``: this detector when it is a
        zoom model, else its refiner (None: neither)."""
        return self if self.is_zoom else self.refiner

    def predict(self, rgb: np.ndarray, centre: tuple[float, float] | None = None) -> GraspRects:
        """The predicted grasp rectangle of one ``(H, W, 3)`` uint8 RGB image, in its pixels.

        ``centre`` ``(x, y)`` (image pixels): where the object is already known to be (e.g.
        from a depth image). The zoom stage then crops about it and the first stage does not
        run (about half the time of both stages); it needs a zoom stage (:attr:`zooms`).
        """
        rgb = check_rgb(rgb, "rgb")
        if centre is None:
            return self.predict_batch([rgb])[0]
        zoom = self.zoom_stage
        if zoom is None:
            raise ValueError("predict(centre=...) needs a zoom stage: this detector has no refiner "
                             "(load it with refiner='auto' or a zoom checkpoint, or give no centre)")
        x, y = (float(c) for c in centre)
        if not (np.isfinite(x) and np.isfinite(y)):
            raise ValueError(f"centre must be finite image pixels (x, y), found {centre!r}")
        return zoom.predict_about([rgb], [_on_image((x, y), rgb)])[0]
