"""SMPL / SMPL-H / AMASS ``.npz`` motions -> HumanMotion, through ``smplx`` and user-supplied
SMPL model files (never downloaded).

The motion file holds ``poses`` (T, 72 or 156: axis-angle, global orientation first),
``trans`` (T, 3), optionally ``betas`` and ``mocap_framerate`` (or ``mocap_frame_rate``,
or ``fps``). AMASS is Z-up already. The model is an SMPL ``.npz`` (``v_template``,
``shapedirs``, ``posedirs``, ``J_regressor``, ``weights``, ``kintree_table``, ``f``) found at
``--smpl PATH`` or ``$KUNGFUBOT_SMPL_MODEL`` (a file, or a folder holding
``SMPL_{GENDER}.npz`` / ``{gender}/model.npz``). It is read with ``allow_pickle=False`` and
handed to smplx as a data structure; pickled ``.pkl`` models are refused unless
``trust_pickle=True``. Body joints only: SMPL-H hand poses are dropped (the G1's hands are
fixed).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from motion.format import MotionValidationError, read_npz
from motion.human import HumanMotion

SMPL_JOINTS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hand", "right_hand",
)  # fmt: skip
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
MODEL_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")
ENV_VAR = "KUNGFUBOT_SMPL_MODEL"


def find_model(model: str | Path | None, gender: str = "neutral") -> Path:
    source = model or os.environ.get(ENV_VAR)
    if not source:
        raise FileNotFoundError(
            f"an SMPL model file is needed: pass --smpl PATH or set ${ENV_VAR} (it is never downloaded)"
        )
    path = Path(source)
    if path.is_dir():
        for candidate in (
            path / f"SMPL_{gender.upper()}.npz",
            path / gender / "model.npz",
            path / f"{gender}.npz",
        ):
            if candidate.is_file():
                return candidate
        raise FileNotFoundError(
            f"{path}: no SMPL model for gender '{gender}' (looked for SMPL_{gender.upper()}.npz, {gender}/model.npz)"
        )
    if not path.is_file():
        raise FileNotFoundError(f"SMPL model not found: {path}")
    return path


def load_model_struct(path: Path, trust_pickle: bool = False):
    from smplx.utils import Struct

    if path.suffix == ".pkl":
        if not trust_pickle:
            raise MotionValidationError(
                f"{path}: pickled SMPL models are refused by default (convert it to .npz, or trust it explicitly)"
            )
        import pickle

        with path.open("rb") as f:
            return Struct(**pickle.load(f, encoding="latin1"))
    arrays = read_npz(path, "plain-array SMPL model")
    missing = [k for k in MODEL_KEYS if k not in arrays]
    if missing:
        raise MotionValidationError(f"{path}: SMPL model lacks {missing}")
    return Struct(**arrays)


def read_smpl_motion(
    path: str | Path, model: str | Path | None = None, gender: str | None = None, trust_pickle: bool = False
) -> HumanMotion:
    path = Path(path)
    arrays = read_npz(path, "SMPL/AMASS")
    for key in ("poses", "trans"):
        if key not in arrays:
            raise MotionValidationError(
                f"{path}: field '{key}' is missing (an SMPL/AMASS motion has poses and trans)"
            )
    for key in ("poses", "trans", "betas"):
        if key in arrays and arrays[key].dtype.kind not in "fiu":
            raise MotionValidationError(f"{path}: field '{key}' must be numeric, got {arrays[key].dtype}")
    poses, trans = arrays["poses"].astype(np.float32), arrays["trans"].astype(np.float32)
    if poses.ndim != 2 or poses.shape[1] not in (72, 156, 165) or trans.shape != (len(poses), 3):
        raise MotionValidationError(f"{path}: field 'poses' has shape {poses.shape}, 'trans' {trans.shape}")
    if len(poses) == 0:
        raise MotionValidationError(f"{path}: field 'poses' has no frames")
    bad = ~np.isfinite(poses).all(axis=1) | ~np.isfinite(trans).all(axis=1)
    if bad.any():
        raise MotionValidationError(f"{path}: frame {int(np.argmax(bad))}: non-finite pose or translation")
    rate = next((arrays[k] for k in ("mocap_framerate", "mocap_frame_rate", "fps") if k in arrays), None)
    if rate is None or rate.size != 1 or rate.dtype.kind not in "fiu":
        raise MotionValidationError(f"{path}: field 'mocap_framerate' is missing or not one number")
    fps = float(rate.reshape(()))
    if not np.isfinite(fps) or fps <= 0:
        raise MotionValidationError(f"{path}: field 'mocap_framerate' must be > 0, got {fps}")
    gender = gender or (str(arrays["gender"]) if "gender" in arrays else "neutral")
    betas = arrays["betas"].astype(np.float32).ravel() if "betas" in arrays else None
    return _smpl_forward(
        path, poses, trans, betas, fps, model, gender, trust_pickle, meta={"source_format": "smpl"}
    )


def _smpl_forward(
    path, poses, trans, betas_given, fps, model, gender, trust_pickle, meta, y_up=False
) -> HumanMotion:
    model_path = find_model(model, gender)
    struct = load_model_struct(model_path, trust_pickle)

    import smplx
    import torch

    num_betas = min(10, struct.shapedirs.shape[-1])
    body = smplx.SMPL(
        model_path=str(model_path), data_struct=struct, num_betas=num_betas, batch_size=len(poses)
    )
    betas = np.zeros((len(poses), num_betas), np.float32)
    if betas_given is not None:
        given = betas_given[:num_betas]
        betas[:, : len(given)] = given
    body_pose = np.zeros((len(poses), 69), np.float32)
    body_pose[:, :63] = poses[:, 3:66]  # 21 body joints; SMPL's two hand joints stay at rest
    with torch.no_grad():
        out = body(
            betas=torch.from_numpy(betas),
            global_orient=torch.from_numpy(poses[:, :3]),
            body_pose=torch.from_numpy(body_pose),
            transl=torch.from_numpy(trans),
        )
    joints = out.joints[:, : len(SMPL_JOINTS)].numpy().astype(float)
    if y_up:  # (x, y, z) Y-up -> (z, x, y) Z-up, as for BVH
        joints = joints[..., [2, 0, 1]]
    motion = HumanMotion(
        fps=fps,
        joint_names=SMPL_JOINTS,
        parents=SMPL_PARENTS,
        positions=joints,
        name=Path(path).stem,
        meta={**meta, "model": str(model_path), "gender": gender},
    )
    motion.validate(str(path))
    return motion


def read_gvhmr(
    path: str | Path, model: str | Path | None = None, fps: float = 30.0, gender: str = "neutral"
) -> HumanMotion:
    """GVHMR's ``hmr4d_results.pt``: ``smpl_params_global`` with ``global_orient`` (T, 3),
    ``body_pose`` (T, 63), ``transl`` (T, 3), ``betas`` (T, 10), in its gravity-aligned
    Y-up world. Loaded with ``torch.load(weights_only=True)`` (tensors and containers only).
    The video's frame rate is not stored: pass ``fps`` (30 by default)."""
    import torch

    path = Path(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise MotionValidationError(f"{path}: not a readable GVHMR result ({exc})") from exc
    params = data.get("smpl_params_global") if isinstance(data, dict) else None
    if not isinstance(params, dict):
        raise MotionValidationError(f"{path}: field 'smpl_params_global' is missing (GVHMR writes it)")
    for key in ("global_orient", "body_pose", "transl"):
        if key not in params:
            raise MotionValidationError(f"{path}: field 'smpl_params_global.{key}' is missing")
    orient = params["global_orient"].reshape(-1, 3).numpy().astype(np.float32)
    body = params["body_pose"].reshape(len(orient), -1).numpy().astype(np.float32)
    trans = params["transl"].reshape(-1, 3).numpy().astype(np.float32)
    if body.shape[1] < 63 or len(trans) != len(orient) or len(orient) == 0:
        raise MotionValidationError(
            f"{path}: smpl_params_global shapes {orient.shape}, {body.shape}, {trans.shape}"
        )
    poses = np.zeros((len(orient), 72), np.float32)
    poses[:, :3], poses[:, 3:66] = orient, body[:, :63]
    bad = ~np.isfinite(poses).all(axis=1) | ~np.isfinite(trans).all(axis=1)
    if bad.any():
        raise MotionValidationError(f"{path}: frame {int(np.argmax(bad))}: non-finite pose or translation")
    betas = (
        params["betas"].reshape(len(orient), -1)[0].numpy().astype(np.float32) if "betas" in params else None
    )
    return _smpl_forward(
        path, poses, trans, betas, fps, model, gender, False, {"source_format": "gvhmr"}, y_up=True
    )
