"""Property-based fuzzing of the motion readers (hypothesis).

Every input either loads as a valid RobotMotion or is refused with the project's own
``MotionValidationError`` naming the file: no other exception escapes, and no pickle
payload runs. Valid generated motions survive a write/read round trip unchanged. The
default run tries 100 cases per reader; ``pytest -m slow`` runs the 1,000-case campaign.
"""

import functools
import io
import tempfile
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from motion.format import MotionValidationError, RobotMotion
from motion.io import load_motion, save_motion
from motion.io.bvh import read_bvh

QUICK = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
CAMPAIGN = settings(
    max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
BASE = load_motion("slow_squat").slice(0, 12)
FIELDS = ("fps", "root_pos", "root_quat", "dof_pos", "contact_mask")


OUTCOMES: Counter = Counter()  # (file kind, outcome): printed after the module (``-s``)


@pytest.fixture(scope="module", autouse=True)
def _print_outcomes():
    yield
    print("\nfuzz outcomes:", dict(sorted(OUTCOMES.items())))


def _refused_or_valid(path: Path, reader=load_motion) -> None:
    try:
        motion = reader(path)
    except MotionValidationError as exc:
        assert str(path.name) in str(exc)  # the error names the file
        OUTCOMES[(path.suffix, type(exc).__name__)] += 1
        return
    OUTCOMES[(path.suffix, "loaded")] += 1
    if isinstance(motion, RobotMotion):
        motion.validate(str(path))  # what loads is valid


def _write(tmp_path: Path, name: str, data: bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


# --------------------------------------------------------------------- npz
@st.composite
def npz_fields(draw):
    arrays = {k: np.asarray(getattr(BASE, k)) for k in FIELDS}
    for key in draw(st.lists(st.sampled_from(FIELDS), max_size=3, unique=True)):
        change = draw(st.sampled_from(["drop", "shape", "nan", "scale", "dtype", "empty"]))
        value = arrays[key]
        if change == "drop":
            arrays.pop(key)
        elif change == "shape":
            arrays[key] = np.resize(value, (draw(st.integers(0, 15)), draw(st.integers(1, 30))))
        elif change == "nan":
            value = np.array(value, dtype=float).copy()
            value.reshape(-1)[draw(st.integers(0, max(value.size - 1, 0)))] = draw(
                st.sampled_from([np.nan, np.inf, -np.inf])
            )
            arrays[key] = value
        elif change == "scale":
            arrays[key] = value * draw(st.floats(-10, 10, allow_nan=False))
        elif change == "dtype":
            arrays[key] = np.asarray(value).astype(draw(st.sampled_from(["int8", "float16", "U3", "bool"])))
        else:
            arrays[key] = np.zeros((0,) + np.shape(value)[1:])
    return arrays


def _npz(tmp_path: Path, arrays: dict) -> Path:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return _write(tmp_path, "fuzz.npz", buffer.getvalue())


def _check_npz(tmp_path, arrays):
    _refused_or_valid(_npz(tmp_path, arrays))


@QUICK
@given(arrays=npz_fields())
def test_npz_reader_refuses_or_loads(tmp_path, arrays):
    _check_npz(tmp_path, arrays)


@given(data=st.binary(max_size=400))
@QUICK
def test_npz_reader_refuses_arbitrary_bytes(tmp_path, data):
    _refused_or_valid(_write(tmp_path, "bytes.npz", data))


def test_npz_with_an_object_array_is_refused_without_unpickling(tmp_path):
    arrays = {k: np.asarray(getattr(BASE, k)) for k in FIELDS}
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for key, value in arrays.items():
            with archive.open(f"{key}.npy", "w") as f:
                np.lib.format.write_array(f, value)
        with archive.open("meta.npy", "w") as f:
            np.lib.format.write_array(f, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    path = _write(tmp_path, "objects.npz", buffer.getvalue())
    with pytest.raises(MotionValidationError, match="objects.npz"):
        load_motion(path)


# --------------------------------------------------------------------- csv, bvh, pkl
CSV_TEXT = st.lists(
    st.lists(
        st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=4)), max_size=40
    ),
    max_size=8,
).map(lambda rows: "\n".join(",".join(row) for row in rows))


@QUICK
@given(text=CSV_TEXT)
def test_csv_reader_refuses_or_loads(tmp_path, text):
    _refused_or_valid(_write(tmp_path, "fuzz.csv", text.encode("utf-8", "surrogatepass")))


@QUICK
@given(data=st.binary(max_size=300))
def test_csv_reader_refuses_bytes(tmp_path, data):
    _refused_or_valid(_write(tmp_path, "bytes.csv", data))


DAMAGE = {"cut": st.floats(0.0, 2.0), "flip": st.floats(0.0, 2.0), "byte": st.integers(0, 255)}


def _damaged(data: bytes, cut: float, flip: float, byte: int) -> bytes:
    """``data`` cut at ``cut`` of its length (>= 1: whole) with the byte at ``flip`` of it
    replaced (>= 1: none)."""
    out = bytearray(data[: max(1, int(cut * len(data)))])
    if flip < 1.0 and int(flip * len(data)) < len(out):
        out[int(flip * len(data))] = byte
    return bytes(out)


@QUICK
@given(**DAMAGE)
def test_bvh_reader_refuses_or_loads_damaged_files(tmp_path, cut, flip, byte):
    from tests.test_bvh import CHAIN_HIERARCHY

    text = CHAIN_HIERARCHY.format(spine=0.5, head=0.3, tip=0.2)
    text += "MOTION\nFrames: 3\nFrame Time: 0.0333333\n" + "\n".join(" ".join(["0.0"] * 12) for _ in range(3))
    _refused_or_valid(_write(tmp_path, "fuzz.bvh", _damaged(text.encode(), cut, flip, byte)), reader=read_bvh)


@QUICK
@given(**DAMAGE)
def test_pbhc_reader_refuses_or_loads_damaged_pickles(tmp_path, cut, flip, byte):
    path = save_motion(BASE, tmp_path / "valid.pkl")
    data = _damaged(path.read_bytes(), cut, flip, byte)
    _refused_or_valid(_write(tmp_path, "fuzz.pkl", data))


@QUICK
@given(payload=st.sampled_from(["os.system", "builtins.eval", "subprocess.call", "builtins.exec"]))
def test_pbhc_reader_never_runs_a_payload(tmp_path, payload):
    module, name = payload.split(".")
    data = (
        b"c"
        + module.encode()
        + b"\n"
        + name.encode()
        + b"\n(S'touch "
        + str(tmp_path / "pwned").encode()
        + b"'\ntR."
    )
    _refused_or_valid(_write(tmp_path, "payload.pkl", data))
    assert not (tmp_path / "pwned").exists()


@QUICK
@given(**DAMAGE, layout=st.sampled_from(["gmr", "beyondmimic"]))
def test_gmr_and_beyondmimic_readers_refuse_or_load_damaged_files(tmp_path, cut, flip, byte, layout):
    suffix = ".pkl" if layout == "gmr" else ".npz"
    path = save_motion(BASE, tmp_path / f"valid{suffix}", format=layout)
    _refused_or_valid(
        _write(tmp_path, f"fuzz_{layout}{suffix}", _damaged(path.read_bytes(), cut, flip, byte))
    )


@functools.cache
def _beyondmimic_base() -> dict:
    with tempfile.TemporaryDirectory() as folder:
        path = save_motion(BASE, Path(folder) / "base.npz", format="beyondmimic")
        with np.load(path) as f:
            return dict(f)


@st.composite
def beyondmimic_fields(draw):
    """BeyondMimic arrays with one field dropped, cut short, retyped, poisoned or scaled."""
    arrays = {k: v.copy() for k, v in _beyondmimic_base().items()}
    key = draw(st.sampled_from(sorted(arrays)))
    change = draw(st.sampled_from(["drop", "reshape", "text", "nan", "scale", "empty"]))
    value = arrays[key]
    if change == "drop":
        arrays.pop(key)
    elif change == "reshape" and value.size > 1:
        arrays[key] = value.reshape(-1)[: value.size - 1]
    elif change == "text":
        arrays[key] = np.array(["x"] * max(1, value.size))
    elif change == "nan" and value.dtype.kind == "f":
        flat = value.reshape(-1)
        flat[draw(st.integers(0, flat.size - 1))] = np.nan
    elif change == "scale" and value.dtype.kind == "f":
        arrays[key] = value * draw(st.floats(-10, 10))
    elif change == "empty":
        arrays[key] = value[:0]
    return arrays


@QUICK
@given(arrays=beyondmimic_fields())
def test_beyondmimic_reader_refuses_or_loads_mutated_fields(tmp_path, arrays):
    path = tmp_path / "bm.npz"
    np.savez(path, **arrays)
    _refused_or_valid(path)


# --------------------------------------------------------------------- round trips
@st.composite
def valid_motions(draw):
    n = draw(st.integers(2, 20))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    from robot.config import load_robot_config

    cfg = load_robot_config()
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return RobotMotion(
        fps=float(draw(st.sampled_from([25.0, 30.0, 50.0, 60.0]))),
        root_pos=rng.uniform(-2, 2, size=(n, 3)),
        root_quat=quat,
        dof_pos=rng.uniform(cfg.dof_lower, cfg.dof_upper, size=(n, cfg.num_dof)),
        contact_mask=rng.integers(0, 2, size=(n, 2)).astype(float),
        name="fuzz",
    )


@QUICK
@given(
    motion=valid_motions(),
    layout=st.sampled_from([(".npz", None), (".pkl", None), (".pkl", "gmr"), (".npz", "beyondmimic")]),
)
def test_valid_motions_round_trip_losslessly(tmp_path, motion, layout):
    suffix, form = layout
    back = load_motion(save_motion(motion, tmp_path / f"m{suffix}", format=form))
    if form == "beyondmimic":  # float32, as BeyondMimic stores it
        np.testing.assert_allclose(back.dof_pos, motion.dof_pos, atol=1e-6)
        np.testing.assert_allclose(back.root_pos, motion.root_pos, atol=1e-6)
        return
    assert back.fps == motion.fps and back.num_frames == motion.num_frames
    np.testing.assert_allclose(back.root_pos, motion.root_pos, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(back.root_quat * motion.root_quat, axis=1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(back.dof_pos, motion.dof_pos, atol=1e-12)


@pytest.mark.slow
@CAMPAIGN
@given(arrays=npz_fields())
def test_npz_campaign(tmp_path, arrays):
    _check_npz(tmp_path, arrays)


@pytest.mark.slow
@CAMPAIGN
@given(**DAMAGE, layout=st.sampled_from(["gmr", "beyondmimic"]))
def test_gmr_and_beyondmimic_campaign(tmp_path, cut, flip, byte, layout):
    test_gmr_and_beyondmimic_readers_refuse_or_load_damaged_files.hypothesis.inner_test(
        tmp_path, cut, flip, byte, layout
    )


@pytest.mark.slow
@CAMPAIGN
@given(arrays=beyondmimic_fields())
def test_beyondmimic_fields_campaign(tmp_path, arrays):
    test_beyondmimic_reader_refuses_or_loads_mutated_fields.hypothesis.inner_test(tmp_path, arrays)


@pytest.mark.slow
@CAMPAIGN
@given(**DAMAGE)
def test_pbhc_campaign(tmp_path, cut, flip, byte):
    test_pbhc_reader_refuses_or_loads_damaged_pickles.hypothesis.inner_test(tmp_path, cut, flip, byte)


# --------------------------------------------------------------------- policies
@functools.cache
def _policy_files() -> tuple[bytes, bytes, str]:
    """A slim checkpoint at Table 8 sizes, its ONNX export and the export's layout JSON."""
    import json

    import torch

    from rl import rewards as R
    from rl.policy import export_onnx
    from rl.ppo import ActorCritic, PPOConfig
    from rl.spaces import actor_obs_layout, critic_extra_size, num_actions

    obs_dim = sum(size for _, size in actor_obs_layout(5, "pbhc"))
    model = ActorCritic(obs_dim, obs_dim + critic_extra_size(), num_actions(), len(R.TERM_NAMES), PPOConfig())
    config = json.dumps({"residual": False, "actor_obs": "pbhc"})
    with tempfile.TemporaryDirectory() as folder:
        pt = Path(folder) / "policy.pt"
        torch.save(
            {"model": model.state_dict(), "obs_dim": obs_dim, "critic_dim": obs_dim + critic_extra_size(),
             "num_terms": len(R.TERM_NAMES), "config": config, "robot": "g1"},
            pt,
        )  # fmt: skip
        onnx = export_onnx(pt, Path(folder) / "actor.onnx")
        return pt.read_bytes(), onnx.read_bytes(), onnx.with_suffix(".json").read_text()


def _refused_or_loaded(load, path: Path) -> None:
    from rl.policy import CheckpointError

    try:
        load(path)
    except CheckpointError as exc:
        assert str(path.with_suffix("")) in str(exc)  # the model or its layout file
        OUTCOMES[(path.suffix, "CheckpointError")] += 1
        return
    OUTCOMES[(path.suffix, "loaded")] += 1


@QUICK
@given(**DAMAGE)
def test_checkpoint_loading_refuses_or_loads_damaged_files(tmp_path, cut, flip, byte):
    from rl.policy import PolicyController

    data = _damaged(_policy_files()[0], cut, flip, byte)
    _refused_or_loaded(PolicyController, _write(tmp_path, "fuzz.pt", data))


@QUICK
@given(**DAMAGE, damage_layout=st.booleans())
def test_onnx_actor_loading_refuses_or_loads_damaged_files(tmp_path, cut, flip, byte, damage_layout):
    from rl.policy import OnnxActorController

    _, onnx, layout = _policy_files()
    if damage_layout:
        path = _write(tmp_path, "fuzz.onnx", onnx)
        (tmp_path / "fuzz.json").write_bytes(_damaged(layout.encode(), cut, flip, byte))
        _refused_or_loaded(OnnxActorController, path)
    else:
        path = _write(tmp_path, "fuzz.onnx", _damaged(onnx, cut, flip, byte))
        (tmp_path / "fuzz.json").write_text(layout)
        _refused_or_loaded(OnnxActorController, path)


def test_a_checkpoint_with_a_pickle_payload_is_refused_and_never_runs(tmp_path):
    import pickle

    from rl.policy import CheckpointError, PolicyController

    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        pickle.dump({"model": Payload()}, f)
    with pytest.raises(CheckpointError, match="evil.pt: not a readable checkpoint"):
        PolicyController(path)
    assert not marker.exists()


@pytest.mark.slow
@CAMPAIGN
@given(**DAMAGE)
def test_checkpoint_campaign(tmp_path, cut, flip, byte):
    test_checkpoint_loading_refuses_or_loads_damaged_files.hypothesis.inner_test(tmp_path, cut, flip, byte)


@pytest.mark.slow
@CAMPAIGN
@given(**DAMAGE, damage_layout=st.booleans())
def test_onnx_campaign(tmp_path, cut, flip, byte, damage_layout):
    test_onnx_actor_loading_refuses_or_loads_damaged_files.hypothesis.inner_test(
        tmp_path, cut, flip, byte, damage_layout
    )


# --------------------------------------------------------------------- SMPL / AMASS
@st.composite
def smpl_fields(draw):
    """An AMASS-style clip with one field dropped, cut, retyped, poisoned or reshaped."""
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    arrays = {
        "poses": rng.normal(scale=0.1, size=(4, 72)),
        "trans": rng.normal(scale=0.1, size=(4, 3)),
        "mocap_framerate": np.float64(30.0),
        "betas": np.zeros(10),
    }
    key = draw(st.sampled_from(sorted(arrays)))
    change = draw(st.sampled_from(["drop", "text", "nan", "shape", "empty", "none"]))
    value = np.asarray(arrays[key])
    if change == "drop":
        arrays.pop(key)
    elif change == "text":
        arrays[key] = np.array(["x"] * max(1, value.size))
    elif change == "nan" and value.size:
        flat = value.astype(float).reshape(-1).copy()
        flat[draw(st.integers(0, flat.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -1.0, 0.0]))
        arrays[key] = flat.reshape(value.shape)
    elif change == "shape":
        arrays[key] = np.zeros(draw(st.sampled_from([(2,), (4, 5), (3, 72), (1, 1, 1)])))
    elif change == "empty":
        arrays[key] = value.reshape(-1)[:0]
    return arrays


@QUICK
@given(arrays=smpl_fields())
def test_smpl_reader_refuses_or_loads(tmp_path, arrays):
    from motion.io.smpl import read_smpl_motion
    from tests.test_smpl import synthetic_model

    if not (tmp_path / "SMPL_NEUTRAL.npz").exists():
        synthetic_model(tmp_path / "SMPL_NEUTRAL.npz")
    path = tmp_path / "clip.npz"
    np.savez(path, **arrays)
    try:
        motion = read_smpl_motion(path, model=tmp_path)
    except MotionValidationError as exc:
        assert path.name in str(exc)
        OUTCOMES[(".npz smpl", type(exc).__name__)] += 1
        return
    OUTCOMES[(".npz smpl", "loaded")] += 1
    assert np.isfinite(motion.positions).all() and motion.fps > 0


@pytest.mark.slow
@CAMPAIGN
@given(arrays=smpl_fields())
def test_smpl_campaign(tmp_path, arrays):
    test_smpl_reader_refuses_or_loads.hypothesis.inner_test(tmp_path, arrays)


@pytest.mark.slow
@CAMPAIGN
@given(text=CSV_TEXT)
def test_csv_campaign(tmp_path, text):
    test_csv_reader_refuses_or_loads.hypothesis.inner_test(tmp_path, text)


@pytest.mark.slow
@CAMPAIGN
@given(**DAMAGE)
def test_bvh_campaign(tmp_path, cut, flip, byte):
    test_bvh_reader_refuses_or_loads_damaged_files.hypothesis.inner_test(tmp_path, cut, flip, byte)
