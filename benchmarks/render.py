"""``kungfubot render MOTION --controller SPEC --out FILE.mp4``: headless video of a rollout.

The robot as simulated, a translucent ghost of the reference, and an overlay with the
time, the frame's root-relative body error (the per-frame term of E_mpbpe) and whether
the robot has fallen. Uses MuJoCo's offscreen renderer (``MUJOCO_GL=egl`` by default,
``osmesa`` works too); where no GL context can be made it says so and exits with code 3.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

NO_GL_EXIT = 3


class NoGLError(RuntimeError):
    pass


def _make_renderer(model, width: int, height: int):
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # noqa: BLE001 -- any GL failure means: cannot render here
        raise NoGLError(
            f"no OpenGL context for offscreen rendering (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): {exc}. "
            "Install Debian's libegl1 libegl-mesa0 libgl1-mesa-dri (or libosmesa6 with MUJOCO_GL=osmesa)."
        ) from exc


def render_frames(
    trajectory,
    width: int = 640,
    height: int = 480,
    every: int = 1,
    ghost_alpha: float = 0.3,
    shadows: bool = False,
):
    """RGB frames (list of HxWx3 uint8) of a Trajectory replayed with its reference ghost."""
    import mujoco
    from PIL import Image, ImageDraw

    from robot.model import default_robot
    from sim.world import World

    world = World()
    model = world.model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    renderer = _make_renderer(model, width, height)
    ghost = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = world.pelvis_id
    camera.distance, camera.azimuth, camera.elevation = 3.0, 135.0, -15.0
    option = mujoco.MjvOption()
    perturb = mujoco.MjvPerturb()

    achieved, reference = trajectory.achieved, trajectory.reference
    robot = default_robot()
    bodies = robot.config.metric_bodies
    pos = robot.body_positions(achieved.root_pos, achieved.root_quat, achieved.dof_pos, bodies)
    ref_pos = robot.body_positions(
        reference.root_pos[: achieved.num_frames],
        reference.root_quat[: achieved.num_frames],
        reference.dof_pos[: achieved.num_frames],
        bodies,
    )
    local_error = np.linalg.norm((pos - pos[:, :1]) - (ref_pos - ref_pos[:, :1]), axis=-1).mean(axis=1)

    def place(data, motion, t):
        data.qpos[:3] = motion.root_pos[t]
        data.qpos[3:7] = motion.root_quat[t]
        data.qpos[world.qpos_idx] = motion.dof_pos[t]
        mujoco.mj_forward(model, data)

    frames = []
    for t in range(0, achieved.num_frames, every):
        place(world.data, achieved, t)
        place(ghost, reference, t)
        renderer.update_scene(world.data, camera, option)
        scene = renderer.scene
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        first = scene.ngeom
        mujoco.mjv_addGeoms(model, ghost, option, perturb, mujoco.mjtCatBit.mjCAT_DYNAMIC, scene)
        for g in range(first, scene.ngeom):
            scene.geoms[g].rgba[:] = (0.2, 0.6, 1.0, ghost_alpha)
        image = Image.fromarray(renderer.render())
        draw = ImageDraw.Draw(image)
        text = f"t {t / achieved.fps:5.2f} s   body error (root-rel.) {1000 * local_error[t]:5.1f} mm"
        draw.rectangle([0, 0, width, 22], fill=(0, 0, 0))
        draw.text((8, 5), text, fill=(255, 255, 255))
        if trajectory.fell and t >= achieved.num_frames - every:
            draw.text((8, 28), "FELL", fill=(255, 60, 60))
        frames.append(np.asarray(image))
    renderer.close()
    return frames


def write_video(frames, path: Path, fps: float) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    else:
        import imageio.v2 as imageio

        with imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=8) as writer:
            for frame in frames:
                writer.append_data(frame)
    return path


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = argparse.ArgumentParser(prog="kungfubot render", description=__doc__.split("\n\n")[0])
    parser.add_argument("motion", help="motion file or built-in name")
    parser.add_argument("--controller", default="qp", help="pd | qp[:BACKEND] | onnx:PATH")
    parser.add_argument("--out", type=Path, required=True, help="FILE.mp4 (or .gif)")
    parser.add_argument("--gif", action="store_true", help="also write FILE.gif beside the mp4")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--fps", type=float, default=25.0, help="video frame rate (frames are subsampled)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seconds", type=float, help="render only the first SECONDS of the clip")
    parser.add_argument("--shadows", action="store_true", help="draw shadows (slow with software GL)")
    args = parser.parse_args(argv)

    from benchmarks.controllers import ControllerSpecError, make_controller
    from motion.format import MotionValidationError
    from motion.io import load_motion
    from sim.rollout import rollout

    try:
        motion = load_motion(args.motion)
        if args.seconds:
            motion = motion.slice(0, int(args.seconds * motion.fps) + 1)
        controller = make_controller(args.controller)
    except (ControllerSpecError, MotionValidationError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    trajectory = rollout(controller, motion, seed=args.seed, progress=True)
    every = max(int(round(trajectory.achieved.fps / args.fps)), 1)
    try:
        frames = render_frames(trajectory, args.width, args.height, every, shadows=args.shadows)
    except NoGLError as exc:
        print(f"render skipped: {exc}", file=sys.stderr)
        return NO_GL_EXIT
    fps = trajectory.achieved.fps / every
    written = [write_video(frames, args.out, fps)]
    if args.gif:
        written.append(write_video(frames, args.out.with_suffix(".gif"), fps))
    status = "fell" if trajectory.fell else "stayed up"
    print(
        f"wrote {', '.join(map(str, written))}: {len(frames)} frames @ {fps:g} fps ({status}, ELR {trajectory.elr:.2f})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
