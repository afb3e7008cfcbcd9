"""Small builders the test modules share."""

from dataclasses import replace

import numpy as np


def hold(motion, frames: int):
    """A motion that holds its first frame for ``frames`` frames."""
    first = motion.slice(0, 1)
    return replace(
        first,
        root_pos=np.repeat(first.root_pos, frames, 0),
        root_quat=np.repeat(first.root_quat, frames, 0),
        dof_pos=np.repeat(first.dof_pos, frames, 0),
        contact_mask=np.repeat(first.contact_mask, frames, 0),
    )
