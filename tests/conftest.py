import os

# MuJoCo picks its GL backend at import: headless EGL for the render test (before any import).
os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"development data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="module")  # one per module, as before: a test may change it
def standing():
    """The standing squat's first frame held for 60 frames (1.2 s)."""
    from motion.io import load_motion
    from tests.helpers import hold

    return hold(load_motion("slow_squat"), 60)
