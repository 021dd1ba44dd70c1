"""Training of the mask + NOCS regressor (library layer; the CLI is :mod:`nerfpose.regress.train_cli`).

CPU efficiency (figures: regress/design.md, benchmarks/train_throughput.py): data are
prepared once into tensors (:mod:`nerfpose.regress.data`); each step augments a batch in torch and
runs ResNet34 + decoder with bf16 autocast and channels_last; the thread count
defaults to the cores idle now (:func:`nerfpose.cores.free_cores`, at least 1), since oversubscribed
threads are many times slower. CUDA is used when present (``device="auto"``). ``backbone="resnet18"`` with a
narrow decoder and ``novel_per_step=0`` (a pre-rendered bank) makes steps cheaper on a CPU;
the step itself is :func:`train_step` on a :func:`sample_batch` (regress/design.md, "Throughput").

The learning rate (a short linear warm-up, then a cosine; :func:`lr_at`) and the ramp-in of the
loss's grad / normal terms follow the *progress*, ``max(step / steps, elapsed / time_budget)``, so a
time-budgeted run anneals properly without knowing its step count in advance. The defaults are the
recipe that learnt fastest per CPU-second on the synthetic blob (table in ``design.md``).

Two files per object (``torch.save`` dicts, read with ``weights_only=True``):

- ``regressor_obj_XXXXXX.pt`` (what ``nerfpose predict`` reads, about 45 MB): ``format``, ``model``
  (parameters in ``weights_dtype``, default float16; buffers float32), ``step``, ``elapsed_s``, ``done``,
  ``obj_id``, ``crop_size``, ``pad``, ``ctx_factor``, ``nocs_mapping`` (``offset_mm``, ``scale_mm``),
  ``dataset`` (root, name, split), ``config``, ``model_vertices`` (float32) / ``model_faces`` (int32):
  the object mesh in the NOCS frame, mm, for the solver's mask renders, decimated to at most
  ``mesh_max_faces`` faces; ``model_path`` and ``model_sha256`` of the full mesh file, ``diameter``,
  ``log`` (rows of the CSV log), ``near_symmetries`` (list of ``{"T": 4x4 obj_from_obj mm, "residual"}``:
  the half-turns the loss allowed, ``TrainConfig.near_symmetry``; empty for most trainings) and, with
  any, ``model_colors`` (uint8, the solver mesh's vertex colours, for ``predict``'s look-alike check).
- ``resume_obj_XXXXXX.pt`` (for ``--resume`` only): float32 model, optimizer state, step, elapsed time,
  log, and the object id / crop size it was trained for.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from nerfpose.atomic import atomic_open, write_text
from nerfpose.cores import free_cores
from nerfpose.datasets import bop_io
from nerfpose.errors import InputError
from nerfpose.regress import distributed
from nerfpose.regress.data import (
    AugmentConfig,
    CropSpec,
    SampleBank,
    find_nocs_mapping,
    load_split,
    make_batch,
    scene_dirs,
)
from nerfpose.regress.functional import LossWeights, NocsMapping, regression_loss
from nerfpose.regress.model import DEFAULT_DECODER, PoseRegressor, normalise
from nerfpose.regress.symmetry import nocs_symmetry_affines, training_symmetries

log = logging.getLogger(__name__)

CKPT_FORMAT = "nerfpose-regressor-2"
RESUME_FORMAT = "nerfpose-regressor-resume-2"
_OLD_FORMATS = ("nerfpose-regressor-1",)
LOG_FIELDS = ("step", "elapsed_s", "lr", "loss", "mask", "mse", "grad", "normal", "s_per_step", "n_novel", "alt")


@dataclass
class TrainConfig:
    """Settings of ``nerfpose train`` (one field per option)."""

    root: str = ""
    """BOP dataset root (weak-label scene + nocs/)."""
    obj_id: int = 1
    split: str = "train"
    scene_ids: list[int] | None = None
    nocs_dir: str = "nocs"
    mask_dir: str = "mask_visib"
    nocs_mapping: str | None = None
    """JSON file with the NOCS mapping (default: found beside the data, see data.find_nocs_mapping)."""
    images_root: str | None = None
    """BOP root holding rgb/, masks and scene_camera.json when ROOT's scenes have none (a reconstruction
    exported to another root)."""
    model_path: str | None = None
    """Object mesh in the NOCS frame (default ROOT/models/obj_XXXXXX.ply)."""
    out_dir: str | None = None
    """Checkpoint folder (default ROOT/checkpoints)."""
    crop_size: int = 64
    pad: float = 1.2
    ctx_factor: float = 1.5
    batch_size: int = 16
    """16 learnt faster per CPU-second than the first version's 32 (see design.md)."""
    lr: float = 2e-3
    """Peak learning rate (AdamW)."""
    weight_decay: float = 1e-4
    schedule: str = "onecycle"
    """"onecycle": linear warm-up over ``warmup_frac`` of the progress from lr/20, then a cosine to
    lr/50; "cosine": the first version's cosine from lr to lr/50, no warm-up."""
    warmup_frac: float = 0.05
    grad_clip: float = 1.0
    """Max global gradient norm (0 = off)."""
    loss_ramp: float = 0.3
    """Ramp the grad and normal terms (l2, l3) in linearly over this fraction of the progress (0 = off:
    the paper's loss from the first step). The loss at the end of the ramp is the paper's."""
    nocs_norm: str = "l1"
    """"l1": absolute NOCS error (default: at equal steps a lower NOCS error and a higher ADD-0.1d than
    "l2", see design.md); "l2": the paper's squared error."""
    epochs: float | None = None
    """Passes over the real instances (default 100 unless steps / time budget are given)."""
    steps: int | None = None
    time_budget_s: float | None = None
    novel_views: bool = True
    novel_frac: float = 0.75
    """Fraction of each batch drawn from the rendered pool."""
    novel_pool: int = 512
    novel_per_step: int = 8
    """Pool entries re-rendered after every step (a mesh render each); 0 = the pool is rendered
    once before training and reused (a pre-rendered bank: no renders in the loop)."""
    novel_max_view_deg: float = 25.0
    near_symmetry: str = "auto"
    """Let the NOCS loss commit to a near-symmetric look-alike target (:mod:`nerfpose.regress.symmetry`,
    ``regression_loss(nocs_alt=...)``): "auto" when the training scenes see the object from opposite
    sides (up + down captures, ``symmetry.two_sided``) and a half-turn of the model within
    ``near_symmetry_tol`` maps views onto others; "on": every such half-turn; "off": never (the plain
    loss). With any, the checkpoint keeps them and the model's colours for ``predict``'s look-alike check."""
    near_symmetry_tol: float = 0.02
    """Largest mean surface distance (fraction of the diameter) of a half-turn counted as a near symmetry."""
    near_symmetry_weight: float = 0.2
    """Weight of the true target beside the best of the look-alikes (``regression_loss``'s ``alt_weight``)."""
    device: str = "auto"
    threads: int = 0
    amp: str = "auto"
    """bf16 autocast: auto (CPU with avx512-bf16/AMX, CUDA with bf16), on, off."""
    channels_last: bool = True
    pretrained: str | None = None
    backbone: str = "resnet34"
    """Encoder (``model.BACKBONES``): the paper's resnet34, or resnet18 (fewer blocks, faster steps)."""
    decoder_channels: tuple[int, int, int, int] = DEFAULT_DECODER
    """Channels of the four decoder stages (narrower = faster steps)."""
    compile: bool = False
    """``torch.compile`` the network (pays only for long runs: the first steps compile)."""
    weights: LossWeights = field(default_factory=LossWeights)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    weights_dtype: str = "float16"
    """Parameters in the model file: float16, bfloat16 or float32 (the resume file is always float32)."""
    mesh_max_faces: int = 30000
    """Faces of the mesh stored in the model file for the solver (quadric decimation above it)."""
    keep_resume: bool = True
    """Keep ``resume_obj_XXXXXX.pt`` (optimizer state, ~6x the model file) after the last step."""
    checkpoint_every_s: float = 120.0
    log_every: int = 10
    resume: bool = False
    seed: int = 0

    @property
    def spec(self) -> CropSpec:
        return CropSpec(self.crop_size, self.pad, self.ctx_factor)


def lr_at(cfg: TrainConfig, frac: float) -> float:
    """Learning rate at training progress ``frac`` in [0, 1] (see ``TrainConfig.schedule``)."""
    if cfg.schedule == "cosine":
        return cfg.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))
    if cfg.schedule != "onecycle":
        raise InputError(f"unknown schedule {cfg.schedule!r} (known: onecycle, cosine)", field="schedule")
    w = max(cfg.warmup_frac, 1e-9)
    if frac < w:
        return cfg.lr * (0.05 + 0.95 * frac / w)
    f = (frac - w) / max(1.0 - w, 1e-9)
    return cfg.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(f, 1.0))))


def checkpoint_path(cfg: TrainConfig) -> Path:
    out = Path(cfg.out_dir) if cfg.out_dir else Path(cfg.root) / "checkpoints"
    return out / f"regressor_obj_{cfg.obj_id:06d}.pt"


def free_threads() -> int:
    """Threads for torch: the cores idle now (:func:`nerfpose.cores.free_cores`), >= 1."""
    return free_cores()


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise InputError("CUDA requested but not available", field="--device")
    return torch.device(name)


def use_bf16(amp: str, device: torch.device) -> bool:
    if amp == "off":
        return False
    if amp == "on":
        return True
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    cpu = torch.cpu
    return bool(getattr(cpu, "_is_amx_tile_supported", lambda: False)()
                or getattr(cpu, "_is_avx512_bf16_supported", lambda: False)())


def resume_path(cfg: TrainConfig) -> Path:
    return checkpoint_path(cfg).with_name(f"resume_obj_{cfg.obj_id:06d}.pt")


def load_checkpoint(path, obj_id: int | None = None, crop_size: int | None = None,
                    formats: tuple[str, ...] = (CKPT_FORMAT, *_OLD_FORMATS)) -> dict:
    """Read a checkpoint; InputError when it is not one, or is for another object / crop size."""
    path = Path(path)
    if not path.is_file():
        raise InputError("checkpoint not found", file=path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many types on bad files
        raise InputError(f"cannot read checkpoint: {e}", file=path) from None
    if not isinstance(ck, dict) or ck.get("format") not in formats:
        raise InputError(f"not a nerfpose regressor checkpoint (format {formats[0]})", file=path)
    if obj_id is not None and int(ck["obj_id"]) != int(obj_id):
        raise InputError(f"checkpoint is for object {int(ck['obj_id'])}, but object {int(obj_id)} was requested",
                         file=path, field="obj_id")
    if crop_size is not None and int(ck["crop_size"]) != int(crop_size):
        raise InputError(f"checkpoint has crop size {int(ck['crop_size'])}, but crop size {int(crop_size)} "
                         "was requested", file=path, field="crop_size")
    return ck


def model_from_checkpoint(ck: dict) -> PoseRegressor:
    """The float32 network of a model (or resume) checkpoint, in eval mode (its ``arch``: backbone and
    decoder channels; resnet34 with the default decoder when the file predates the field)."""
    arch = ck.get("arch") or {}
    net = PoseRegressor(backbone=str(arch.get("backbone", "resnet34")),
                        decoder_channels=tuple(int(c) for c in arch.get("decoder_channels", DEFAULT_DECODER)))
    net.load_state_dict({k: (v.float() if v.is_floating_point() else v) for k, v in ck["model"].items()})
    net.eval()
    return net


_DTYPES = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32}


def compact_state(net: torch.nn.Module, dtype: str) -> dict:
    """State dict with parameters cast to ``dtype`` (buffers such as BN statistics stay float32)."""
    if dtype not in _DTYPES:
        raise InputError(f"unknown weights dtype {dtype!r} (known: {', '.join(_DTYPES)})", field="weights_dtype")
    params = {k for k, _ in net.named_parameters()}
    return {k: (v.detach().cpu().to(_DTYPES[dtype]) if k in params and v.is_floating_point() else v.detach().cpu())
            for k, v in net.state_dict().items()}


def solver_mesh(verts: np.ndarray, faces: np.ndarray, max_faces: int,
                colours: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(V, 3) float32 mm, (F, 3) int32, (V, 3) uint8 vertex colours or None: the mesh (and its colours),
    quadric-decimated to ``max_faces`` when larger."""
    if max_faces > 0 and len(faces) > max_faces:
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(verts, np.float64)),
                                      o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
        if colours is not None:
            m.vertex_colors = o3d.utility.Vector3dVector(np.asarray(colours, np.float64)[:, :3] / 255.0)
        m = m.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
        verts, faces = np.asarray(m.vertices), np.asarray(m.triangles)
        if colours is not None:
            colours = np.asarray(m.vertex_colors) * 255.0 if m.has_vertex_colors() else None
        log.info("solver mesh decimated to %d faces", len(faces))
    if colours is not None:
        colours = np.clip(np.round(np.asarray(colours, np.float64)[:, :3]), 0, 255).astype(np.uint8)
    return np.asarray(verts, np.float32), np.asarray(faces, np.int32), colours


def mesh_vertex_colours(mesh) -> np.ndarray | None:
    """(V, 3) uint8 vertex colours of a trimesh mesh (a UV texture sampled at the vertices), or None."""
    vis = getattr(mesh, "visual", None)
    if vis is None:
        return None
    try:
        if getattr(vis, "kind", None) == "texture":
            vis = vis.to_color()
        if getattr(vis, "kind", None) not in ("vertex", "face"):
            return None
        vc = np.asarray(vis.vertex_colors)
    except Exception:  # noqa: BLE001 - trimesh raises many types on odd materials
        return None
    return vc[:, :3].astype(np.uint8) if vc.ndim == 2 and len(vc) == len(mesh.vertices) else None


def _sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _save(path: Path, obj: dict) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    with atomic_open(path, "wb") as f:
        f.write(buf.getvalue())


def write_log_csv(path: Path, rows: list[dict]) -> None:
    s = io.StringIO()
    w = csv.DictWriter(s, fieldnames=list(LOG_FIELDS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in LOG_FIELDS})
    write_text(path, s.getvalue())


def plot_loss_curve(path: Path, rows: list[dict], width: int = 640, height: int = 360) -> None:
    """Loss (log scale) against step as a PNG, drawn with OpenCV (no plotting library needed)."""
    img = np.full((height, width, 3), 255, np.uint8)
    ml, mr, mt, mb = 60, 20, 20, 40
    cv2.rectangle(img, (ml, mt), (width - mr, height - mb), (0, 0, 0), 1)
    pts = [(r["step"], r["loss"]) for r in rows if np.isfinite(r.get("loss", np.nan)) and r["loss"] > 0]
    if len(pts) >= 2:
        s = np.array([p[0] for p in pts], float)
        lv = np.log10(np.array([p[1] for p in pts], float))
        s0, s1 = s.min(), max(s.max(), s.min() + 1)
        l0, l1 = lv.min(), max(lv.max(), lv.min() + 1e-3)
        x = ml + (s - s0) / (s1 - s0) * (width - ml - mr)
        y = height - mb - (lv - l0) / (l1 - l0) * (height - mt - mb)
        cv2.polylines(img, [np.stack([x, y], 1).astype(np.int32)], False, (200, 60, 0), 2, cv2.LINE_AA)
        cv2.putText(img, f"{10 ** l1:.3g}", (2, mt + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        cv2.putText(img, f"{10 ** l0:.3g}", (2, height - mb), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        cv2.putText(img, f"step {int(s1)}", (width - mr - 90, height - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1)
    cv2.putText(img, "training loss (log)", (ml + 5, mt + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    bop_io.save_png(path, img)


def _novel_renderer(cfg: TrainConfig, bank: SampleBank, mapping: NocsMapping, mesh):
    from nerfpose.regress.novel_views import NovelViewRenderer

    try:
        return NovelViewRenderer(mesh, mapping, bank.cam_from_obj, bank.K, cfg.spec,
                                 max_view_deg=cfg.novel_max_view_deg, n_threads=1)
    except ValueError as e:
        log.warning("novel views off: %s", e)
        return None


def sample_batch(bank: SampleBank, pool: SampleBank | None, cfg: TrainConfig,
                 g: torch.Generator, batch_size: int | None = None) -> tuple[dict[str, torch.Tensor], int]:
    """One augmented batch (``make_batch``'s dict, ``batch_size`` rows, default ``cfg.batch_size``; under
    torchrun this rank's share): ``novel_frac`` of it from the rendered ``pool`` (when there is one), the
    rest from the real ``bank``. Returns (batch, rows rendered)."""
    B = cfg.batch_size if batch_size is None else batch_size
    n_nov = int(round(B * cfg.novel_frac)) if pool is not None and len(pool) else 0
    idx = torch.randint(0, len(bank), (B - n_nov,), generator=g)
    batch = make_batch(bank, idx, cfg.spec, cfg.augment, g)
    if n_nov:
        b2 = make_batch(pool, torch.randint(0, len(pool), (n_nov,), generator=g), cfg.spec, cfg.augment, g)
        # (the pool has bank.backgrounds as its real backgrounds too)
        batch = {k: torch.cat([batch[k], b2[k]]) for k in batch}
    return batch, n_nov


def symmetric_targets(nocs: torch.Tensor, valid: torch.Tensor,
                      affines: list[tuple[np.ndarray, np.ndarray]]) -> torch.Tensor | None:
    """(K, B, 3, H, W) targets of NOCS maps ``nocs`` (B, 3, H, W) under K NOCS affines
    (:func:`nerfpose.regress.symmetry.nocs_symmetry_affines`), clamped to [0, 1], 0 outside ``valid``
    (B, 1, H, W); None without affines."""
    if not affines:
        return None
    outs = []
    for M, b in affines:
        Mt = torch.as_tensor(M, dtype=nocs.dtype, device=nocs.device)
        bt = torch.as_tensor(b, dtype=nocs.dtype, device=nocs.device)
        outs.append((torch.einsum("ij,bjhw->bihw", Mt, nocs) + bt.view(1, 3, 1, 1)).clamp(0, 1) * valid)
    return torch.stack(outs)


def train_step(net: torch.nn.Module, opt: torch.optim.Optimizer, batch: dict[str, torch.Tensor],
               weights: LossWeights, cfg: TrainConfig, device: torch.device, bf16: bool,
               params=None, nocs_affines: list | None = None) -> dict[str, torch.Tensor]:
    """One optimisation step on ``batch`` (forward in bf16 autocast when ``bf16``, the loss in float32,
    backward, gradient clipping of ``params`` (default ``net``'s), ``opt.step()``). Returns the loss terms.
    ``net`` may be a wrapper (``torch.compile``, DDP) of the module whose parameters ``opt`` holds.
    ``nocs_affines``: the near symmetries' NOCS affines the loss may commit to (:func:`symmetric_targets`)."""
    x = normalise(batch["rgb"]).to(device)
    if cfg.channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
        mask_logit, nocs = net(x)
    tgt, valid = batch["nocs"].to(device), batch["valid"].to(device)
    losses = regression_loss(mask_logit, nocs, batch["mask"].to(device), tgt, weights, nocs_valid=valid,
                             nocs_norm=cfg.nocs_norm, nocs_alt=symmetric_targets(tgt, valid, nocs_affines or []),
                             alt_weight=cfg.near_symmetry_weight)
    opt.zero_grad(set_to_none=True)
    losses["loss"].backward()
    if cfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(list(params) if params is not None else net.parameters(), cfg.grad_clip)
    opt.step()
    return losses


def train(cfg: TrainConfig, progress: Callable[[dict], None] | None = None) -> dict:
    """Train (or resume) one object's regressor. Returns a summary dict (checkpoint path, steps, ...).

    ``progress(row)`` is called every ``log_every`` steps with the CSV log row.
    """
    root = Path(cfg.root)
    if not root.is_dir():
        raise InputError("dataset root not found", file=root)
    ck_path = checkpoint_path(cfg)
    rs_path = resume_path(cfg)
    resume_ck = None
    if cfg.resume and rs_path.is_file():
        resume_ck = load_checkpoint(rs_path, cfg.obj_id, cfg.crop_size, formats=(RESUME_FORMAT,))
    elif cfg.resume and ck_path.is_file():  # a first-format checkpoint holds the optimizer itself
        resume_ck = load_checkpoint(ck_path, cfg.obj_id, cfg.crop_size)
        if "optimizer" not in resume_ck:
            raise InputError("no resume state beside the checkpoint", file=rs_path,
                             hint="train again without --resume")
    dd = distributed.from_env()  # torchrun: this rank (no-op hooks without it)
    device = dd.device(pick_device(cfg.device))
    dd.init(device)
    threads = cfg.threads if cfg.threads > 0 else max(1, free_threads() // dd.world)
    if device.type == "cpu":
        torch.set_num_threads(threads)
    bf16 = use_bf16(cfg.amp, device)
    torch.manual_seed(cfg.seed)
    g = torch.Generator().manual_seed(dd.seed(cfg.seed))
    rng = np.random.default_rng(dd.seed(cfg.seed))
    spec = cfg.spec

    t_load = time.perf_counter()
    scenes = scene_dirs(root, cfg.split, cfg.scene_ids, cfg.obj_id)
    mapping = find_nocs_mapping(root, scenes[0], cfg.obj_id, cfg.nocs_mapping)
    bank = load_split(root, cfg.split, cfg.obj_id, spec, cfg.scene_ids, cfg.nocs_dir, cfg.mask_dir,
                      images_root=cfg.images_root)
    model_path = Path(cfg.model_path) if cfg.model_path else root / "models" / f"obj_{cfg.obj_id:06d}.ply"
    mesh = bop_io.load_ply(model_path)
    verts = np.asarray(mesh.vertices, np.float64)
    diameter = float(np.linalg.norm(verts.max(0) - verts.min(0)))
    minfo = root / "models" / "models_info.json"
    if cfg.model_path is None and minfo.is_file():
        infos = bop_io.load_models_info(minfo)
        if cfg.obj_id in infos:
            diameter = infos[cfg.obj_id].diameter
    log.info("loaded %d instances of object %d in %.1f s (%s, %d threads, bf16 %s)", len(bank), cfg.obj_id,
             time.perf_counter() - t_load, device, threads, bf16)
    syms, sym_info = training_symmetries(cfg.near_symmetry, verts, np.asarray(mesh.faces), bank.cam_from_obj,
                                         np.array([k[0] for k in bank.keys]), cfg.near_symmetry_tol)
    sym_affines = nocs_symmetry_affines(syms, mapping.offset_mm, mapping.scale_mm)
    if syms:
        log.info("near symmetries in the loss: %s", sym_info["candidates"])
    novel = _novel_renderer(cfg, bank, mapping, mesh) if cfg.novel_views else None
    pool = None
    if novel is not None:
        pool = novel.render_bank(cfg.novel_pool, rng, g, bank.backgrounds)
        pool.backgrounds = bank.backgrounds
        log.info("rendered %d novel views", len(pool))

    net = PoseRegressor(pretrained_path=cfg.pretrained, backbone=cfg.backbone,
                        decoder_channels=tuple(cfg.decoder_channels)).to(device)
    if cfg.channels_last:
        net = net.to(memory_format=torch.channels_last)
    fwd = torch.compile(net) if cfg.compile else net
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, elapsed0, rows = 0, 0.0, []
    if resume_ck is not None:
        arch = resume_ck.get("arch") or {"backbone": "resnet34", "decoder_channels": list(DEFAULT_DECODER)}
        if arch != net.arch:
            raise InputError(f"resume state is a {arch['backbone']} {arch['decoder_channels']}, but a "
                             f"{net.arch['backbone']} {net.arch['decoder_channels']} was requested", file=rs_path,
                             field="backbone", hint="pass the same --backbone / --decoder-channels, or train anew")
        net.load_state_dict(resume_ck["model"])
        opt.load_state_dict(resume_ck["optimizer"])
        step, elapsed0, rows = int(resume_ck["step"]), float(resume_ck["elapsed_s"]), list(resume_ck.get("log", []))
        log.info("resumed %s at step %d (%.0f s)", ck_path, step, elapsed0)
    fwd = dd.wrap(net, device)

    n_real = len(bank)
    steps_per_epoch = max(1, math.ceil(n_real / cfg.batch_size))
    total_steps = cfg.steps
    if total_steps is None and cfg.epochs is not None:
        total_steps = int(math.ceil(cfg.epochs * steps_per_epoch))
    if total_steps is None and cfg.time_budget_s is None:
        total_steps = 100 * steps_per_epoch
    ring = 0

    def progress_frac(s: int, el: float) -> float:
        f = 0.0
        if total_steps:
            f = max(f, s / total_steps)
        if cfg.time_budget_s:
            f = max(f, el / cfg.time_budget_s)
        return min(f, 1.0)

    sverts, sfaces, scolours = solver_mesh(verts, np.asarray(mesh.faces), cfg.mesh_max_faces,
                                           mesh_vertex_colours(mesh) if syms else None)
    meta = {"obj_id": int(cfg.obj_id), "crop_size": int(cfg.crop_size), "config": _cfg_json(cfg), "arch": net.arch}
    model_meta = {
        **meta, "format": CKPT_FORMAT, "pad": float(cfg.pad), "ctx_factor": float(cfg.ctx_factor),
        "nocs_mapping": mapping.to_json(), "dataset": {"root": str(root.resolve()), "name": root.name, "split": cfg.split},
        "model_vertices": torch.from_numpy(sverts), "model_faces": torch.from_numpy(sfaces), "diameter": diameter,
        "model_path": str(model_path.resolve()), "model_sha256": _sha256(model_path),
        "near_symmetries": [{"T": s.T.tolist(), "residual": float(s.residual)} for s in syms]}
    if scolours is not None:
        model_meta["model_colors"] = torch.from_numpy(scolours)

    def save_all(done: bool) -> None:
        if not dd.is_main:
            return
        state = {"step": step, "elapsed_s": elapsed, "done": done, "log": rows}
        _save(rs_path, {**meta, **state, "format": RESUME_FORMAT,
                        "model": {k: v.detach().cpu() for k, v in net.state_dict().items()},
                        "optimizer": opt.state_dict()})
        _save(ck_path, {**model_meta, **state, "model": compact_state(net, cfg.weights_dtype)})
        write_log_csv(ck_path.with_suffix(".csv"), rows)
        plot_loss_curve(ck_path.with_name(ck_path.stem + "_loss.png"), rows)

    net.train()
    cpu0 = time.process_time()
    t_start = time.perf_counter()
    last_ck = t_start
    elapsed = elapsed0
    acc: dict[str, float] = {}
    n_acc = 0
    t_win = time.perf_counter()
    while progress_frac(step, elapsed) < 1.0:
        frac = progress_frac(step, elapsed)
        lr = lr_at(cfg, frac)
        for gr in opt.param_groups:
            gr["lr"] = lr
        ramp = min(1.0, frac / cfg.loss_ramp) if cfg.loss_ramp > 0 else 1.0
        weights = replace(cfg.weights, l2=cfg.weights.l2 * ramp, l3=cfg.weights.l3 * ramp)
        batch, n_nov = sample_batch(bank, pool, cfg, g, dd.shard(cfg.batch_size))
        losses = train_step(fwd, opt, batch, weights, cfg, device, bf16, params=net.parameters(),
                            nocs_affines=sym_affines)
        step += 1
        for k, v in losses.items():
            acc[k] = acc.get(k, 0.0) + float(v.detach())
        n_acc += 1
        if novel is not None and cfg.novel_per_step > 0:
            new = novel.render_bank(cfg.novel_per_step, rng, g, bank.backgrounds)
            k = len(new)
            if k:
                sl = (torch.arange(k) + ring) % len(pool)
                pool.rgb[sl], pool.mask[sl], pool.nocs[sl], pool.valid[sl] = new.rgb, new.mask, new.nocs, new.valid
                pool.cam_from_obj[sl.numpy()], pool.K[sl.numpy()] = new.cam_from_obj, new.K
                pool.squares[sl.numpy()] = new.squares
                ring = (ring + k) % len(pool)
        now = time.perf_counter()
        elapsed = dd.sync_elapsed(elapsed0 + (now - t_start))
        finished = progress_frac(step, elapsed) >= 1.0
        if step % cfg.log_every == 0 or finished:
            row = {"step": step, "elapsed_s": round(elapsed, 2), "lr": lr,
                   **dd.mean({k: v / n_acc for k, v in acc.items()}), "s_per_step": (now - t_win) / n_acc,
                   "n_novel": n_nov}
            rows.append(row)
            acc, n_acc, t_win = {}, 0, now
            if progress is not None:
                progress(row)
        if now - last_ck > cfg.checkpoint_every_s and not finished:
            save_all(False)
            last_ck = time.perf_counter()
    save_all(True)
    if not cfg.keep_resume and dd.is_main:
        rs_path.unlink(missing_ok=True)
    dd.barrier()  # the files are written before any rank returns
    dd.close()
    sps = [r["s_per_step"] for r in rows]
    return {"checkpoint": str(ck_path), "resume_checkpoint": str(rs_path), "steps": step, "elapsed_s": elapsed, "instances": n_real,
            "novel_views": pool is not None, "median_s_per_step": float(np.median(sps)) if sps else float("nan"),
            "final_loss": rows[-1]["loss"] if rows else float("nan"), "device": str(device), "threads": threads,
            "loop_cpu_s": time.process_time() - cpu0, "arch": net.arch, "near_symmetry": sym_info,
            "bf16": bf16, "rank": dd.rank, "world_size": dd.world}


def _cfg_json(cfg: TrainConfig) -> dict:
    d = asdict(cfg)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
