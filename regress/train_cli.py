"""Train the mask + NOCS regressor of one object on a BOP split with NOCS maps.

Reads DATASET_ROOT/SPLIT/*/ (rgb/, mask_visib/, nocs/, scene_gt_info.json, scene_camera.json,
scene_gt.json) and DATASET_ROOT/models/obj_XXXXXX.ply (the object in the NOCS frame, for novel views
and the solver's mask renders); writes checkpoints/regressor_obj_XXXXXX.pt, a CSV log beside it and a
loss-curve PNG. Training stops after --steps, --epochs or --time-budget, whichever comes first.

Under ``torchrun --nproc-per-node N -m nerfpose.app.cli train ...`` it trains data-parallel (DDP; gloo on
CPU, nccl on CUDA): --batch-size is the global batch, split across the N processes; rank 0 alone writes
the same checkpoint files (:mod:`nerfpose.regress.distributed`).
"""

from __future__ import annotations

import argparse
import os

# Defaults as in nerfpose.regress.train.TrainConfig (not imported here: --help stays torch-free).
_D = {"lr": 2e-3, "schedule": "onecycle", "grad_clip": 1.0, "loss_ramp": 0.3, "nocs_norm": "l1",
      "weights_dtype": "float16", "novel_frac": 0.75, "novel_pool": 512, "batch_size": 16, "novel_per_step": 8,
      "backbone": "resnet34", "near_symmetry": "auto", "near_symmetry_tol": 0.02, "near_symmetry_weight": 0.2}
_DECODER = "256,128,64,64"  # TrainConfig.decoder_channels


#: ``--augment``'s presets, the keys of ``regress.data.AUGMENT_PRESETS`` (named here so that building the
#: parser does not import torch; tests/regress check that the two agree).
AUGMENT_NAMES = ("capture", "scene", "occluded")


def _floats(s: str, n: int, name: str) -> tuple[float, ...]:
    from nerfpose.errors import InputError

    try:
        v = tuple(float(x) for x in s.split(","))
    except ValueError:
        raise InputError(f"expected {n} comma-separated numbers, got {s!r}", field=name) from None
    if len(v) != n:
        raise InputError(f"expected {n} comma-separated numbers, got {len(v)}", field=name)
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", metavar="DATASET_ROOT", help="BOP dataset root with SPLIT/SSSSSS scenes and nocs/")
    parser.add_argument("--obj-id", type=int, default=1)
    parser.add_argument("--split", default="train")
    parser.add_argument("--scene-ids", type=int, nargs="*", default=None)
    parser.add_argument("--epochs", type=float, default=None, help="passes over the real instances")
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--time-budget", type=float, default=None, metavar="MIN", help="minutes of training")
    parser.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda, cuda:N")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = the free cores)")
    parser.add_argument("--amp", choices=("auto", "on", "off"), default="auto", help="bf16 autocast")
    parser.add_argument("--no-channels-last", action="store_true")
    parser.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    parser.add_argument("--drop-resume", action="store_true",
                        help="delete the resume file (optimizer state, ~6x the model) after the last step")
    parser.add_argument("--out", default=None, help="checkpoint folder (default DATASET_ROOT/checkpoints)")
    parser.add_argument("--crop-size", type=int, default=64)
    parser.add_argument("--pad", type=float, default=1.2, help="crop side / box side")
    parser.add_argument("--batch-size", type=int, default=_D["batch_size"])
    parser.add_argument("--lr", type=float, default=_D["lr"], help="peak learning rate (AdamW)")
    parser.add_argument("--schedule", choices=("onecycle", "cosine"), default=_D["schedule"],
                        help="onecycle: warm-up then cosine; cosine: no warm-up (the first version)")
    parser.add_argument("--grad-clip", type=float, default=_D["grad_clip"], help="max gradient norm (0 = off)")
    parser.add_argument("--loss-ramp", type=float, default=_D["loss_ramp"],
                        help="ramp the grad/normal loss terms in over this fraction of training (0 = off)")
    parser.add_argument("--nocs-loss", choices=("l2", "l1"), default=_D["nocs_norm"],
                        help="l1: absolute NOCS error (default); l2: the paper's squared error")
    parser.add_argument("--weights-dtype", choices=("float16", "bfloat16", "float32"),
                        default=_D["weights_dtype"], help="parameters in the model file")
    parser.add_argument("--images-root", default=None,
                        help="BOP root with rgb/, masks, scene_camera.json when DATASET_ROOT's scenes have none")
    parser.add_argument("--nocs-dir", default="nocs")
    parser.add_argument("--mask-dir", default="mask_visib")
    parser.add_argument("--nocs-mapping", default=None, help="JSON with offset_mm, scale_mm (default: found)")
    parser.add_argument("--model", default=None, help="object mesh in the NOCS frame (default models/obj_XXXXXX.ply)")
    parser.add_argument("--no-novel-views", action="store_true", help="train on the real frames only")
    parser.add_argument("--novel-frac", type=float, default=_D["novel_frac"],
                        help="fraction of each batch rendered")
    parser.add_argument("--novel-pool", type=int, default=_D["novel_pool"],
                        help="rendered views kept (made before training, then refreshed every step)")
    parser.add_argument("--novel-refresh", type=int, default=_D["novel_per_step"], metavar="N",
                        help="pool views re-rendered after every step (0 = render the pool once and reuse it)")
    parser.add_argument("--backbone", choices=("resnet34", "resnet18"), default=_D["backbone"],
                        help="encoder: the paper's resnet34, or the lighter resnet18")
    parser.add_argument("--decoder-channels", default=_DECODER, metavar="C1,C2,C3,C4",
                        help="channels of the four decoder stages")
    parser.add_argument("--compile", action="store_true", help="torch.compile the network (long runs only)")
    parser.add_argument("--augment", choices=AUGMENT_NAMES, default="capture",
                        help="augmentation preset (regress.data.AUGMENT_PRESETS): capture (the defaults), scene "
                             "(also light, tone, highlight and blur jitter, fewer of the capture's own backgrounds: "
                             "for test images in other scenes) or occluded (heavier occluders: more often, larger)")
    parser.add_argument("--near-symmetry", choices=("auto", "on", "off"), default=_D["near_symmetry"],
                        help="let the NOCS loss commit to a near-symmetric look-alike target (regress/symmetry.py): "
                             "auto = when the views see the object from opposite sides (up + down captures)")
    parser.add_argument("--near-symmetry-tol", type=float, default=_D["near_symmetry_tol"], metavar="FRAC",
                        help="largest mean surface distance of a near symmetry, fraction of the diameter")
    parser.add_argument("--near-symmetry-weight", type=float, default=_D["near_symmetry_weight"], metavar="W",
                        help="weight of the true target beside the best look-alike")
    parser.add_argument("--loss-weights", default="1,1,1,0.1,0.5", help="w1,w2,l1,l2,l3 of the loss")
    parser.add_argument("--pretrained", default=None, help="local torchvision resnet34 ImageNet weights file")
    parser.add_argument("--checkpoint-every", type=float, default=120.0, metavar="S")
    parser.add_argument("--seed", type=int, default=0)


def config_from_args(args):
    from nerfpose.errors import InputError
    from nerfpose.regress.data import AUGMENT_PRESETS, AugmentConfig
    from nerfpose.regress.functional import LossWeights
    from nerfpose.regress.train import TrainConfig

    if args.crop_size < 32 or args.crop_size % 32:
        raise InputError(f"crop size must be a positive multiple of 32, got {args.crop_size}", field="--crop-size")
    w = _floats(args.loss_weights, 5, "--loss-weights")
    dec = _floats(args.decoder_channels, 4, "--decoder-channels")
    if any(c < 1 or c != int(c) for c in dec):
        raise InputError(f"decoder channels must be positive integers, got {args.decoder_channels!r}",
                         field="--decoder-channels")
    return TrainConfig(
        root=args.root, obj_id=args.obj_id, split=args.split, scene_ids=args.scene_ids or None,
        images_root=args.images_root, nocs_dir=args.nocs_dir, mask_dir=args.mask_dir, nocs_mapping=args.nocs_mapping, model_path=args.model,
        out_dir=args.out, crop_size=args.crop_size, pad=args.pad, batch_size=args.batch_size, lr=args.lr,
        schedule=args.schedule, grad_clip=args.grad_clip, loss_ramp=args.loss_ramp, nocs_norm=args.nocs_loss,
        weights_dtype=args.weights_dtype, novel_pool=args.novel_pool, novel_per_step=args.novel_refresh,
        backbone=args.backbone, decoder_channels=tuple(int(c) for c in dec), compile=args.compile, epochs=args.epochs, steps=args.steps,
        time_budget_s=None if args.time_budget is None else 60.0 * args.time_budget,
        novel_views=not args.no_novel_views, novel_frac=args.novel_frac, device=args.device, threads=args.threads,
        amp=args.amp, channels_last=not args.no_channels_last, pretrained=args.pretrained,
        weights=LossWeights(*w), checkpoint_every_s=args.checkpoint_every, resume=args.resume,
        keep_resume=not args.drop_resume, seed=args.seed, near_symmetry=args.near_symmetry,
        near_symmetry_tol=args.near_symmetry_tol, near_symmetry_weight=args.near_symmetry_weight,
        augment=AugmentConfig(**AUGMENT_PRESETS[args.augment]))


def run(args) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import json

    from nerfpose.progress import progress_bar as tqdm
    from nerfpose.regress.train import train

    cfg = config_from_args(args)
    bars: list = []

    def progress(row: dict) -> None:
        if os.environ.get("RANK", "0") != "0":  # torchrun: one bar, rank 0's
            return
        if not bars:
            bars.append(tqdm(desc="train", unit="step", total=cfg.steps))
        bar = bars[0]
        bar.set_postfix(loss=f"{row['loss']:.4f}", mask=f"{row['mask']:.4f}", mse=f"{row['mse']:.4f}",
                        s_step=f"{row['s_per_step']:.2f}", refresh=False)
        bar.update(row["step"] - bar.n)

    summary = train(cfg, progress)
    for b in bars:
        b.close()
    from pathlib import Path

    from nerfpose.atomic import write_json

    if summary.get("rank", 0) != 0:  # torchrun: rank 0 writes the report
        return 0
    write_json(Path(summary["checkpoint"]).with_name(Path(summary["checkpoint"]).stem + "_report.json"), summary)
    print(json.dumps(summary, indent=2))
    return 0
