"""Off-screen pictures of evaluated episodes: PNG filmstrips (the paper's Figs. 4 and 8) and a GIF.

Episodes are replayed, not re-simulated: the recorded joint angles and the target are written
into a C MuJoCo model of the scene and drawn from its ``overview`` camera.

MuJoCo chooses its OpenGL backend once, when it is first imported, and importing it with a
backend whose libraries are missing fails outright. So the drawing runs in a child process
(``python -m mjx_ur5.evaluation.render``) that sets ``MUJOCO_GL`` (``egl`` unless the user chose
one) before it imports MuJoCo; the parent, which imported MuJoCo long before, is unaffected, and
a machine without OpenGL gets a clear error instead of a crash.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from mjx_ur5.env.config import EnvConfig, scene_path
from mjx_ur5.messages import first_line

DEFAULT_GL = "egl"
CAMERA = "overview"
FRAME_SIZE = (320, 240)  # width, height of one picture
FILMSTRIP_FRAMES = 5     # pictures per episode, from the start to the end
GIF_FRAME_STEPS = 4      # control steps between two GIF frames
GIF_HOLD_SECONDS = 0.6   # the last picture of each episode stays this long
INSTALL_HINT = ("off-screen rendering needs EGL (Debian/Ubuntu: apt-get install libegl1 libgl1; "
                "MUJOCO_GL=egl, the default) or OSMesa (apt-get install libosmesa6, then set "
                "MUJOCO_GL=osmesa)")


class RenderError(RuntimeError):
    """Rendering is impossible here (no OpenGL) or failed."""


@dataclasses.dataclass(frozen=True)
class Clip:
    """One recorded episode to draw."""

    index: int               # position in the held-out set
    joint_angles: np.ndarray  # (steps + 1, n_actuated) executed angles, start included
    target: np.ndarray       # (3,)
    success: bool
    final_distance: float    # m
    half_plane: str          # 'left' or 'right' of the robot as the camera sees it


# --- choosing what to draw (no OpenGL needed) -----------------------------------------------
def image_right_axis(model: mujoco.MjModel) -> np.ndarray:
    """Unit horizontal vector (3,) pointing to the right of the ``overview`` camera's image
    (world +y if the scene has no such camera)."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
    if cam < 0:
        return np.array([0.0, 1.0, 0.0])
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    right = data.cam_xmat[cam].reshape(3, 3)[:, 0].copy()
    right[2] = 0.0
    return right / np.linalg.norm(right)


def half_planes(model: mujoco.MjModel, targets: np.ndarray) -> np.ndarray:
    """'right' or 'left' (B,): the side of the vertical plane through the base axis and the
    camera's line of sight on which each target (B, 3) lies (the paper's Fig. 8 half planes)."""
    side = np.asarray(targets, np.float64) @ image_right_axis(model)
    return np.where(side >= 0.0, "right", "left")


def choose_episodes(success: np.ndarray, sides: np.ndarray, count: int) -> list[int]:
    """Up to ``count`` episode indices alternating right and left half planes, successes first,
    each side in held-out order (so a good checkpoint shows arrivals on both sides)."""
    success, sides = np.asarray(success, bool), np.asarray(sides)
    queues = {}
    for side in ("right", "left"):
        idx = np.flatnonzero(sides == side)
        queues[side] = list(idx[np.argsort(~success[idx], kind="stable")])
    chosen: list[int] = []
    while len(chosen) < count and (queues["right"] or queues["left"]):
        for side in ("right", "left"):
            if queues[side] and len(chosen) < count:
                chosen.append(int(queues[side].pop(0)))
    return chosen


def make_clips(env_cfg: EnvConfig, traj, success: np.ndarray, final_distance: np.ndarray,
               count: int) -> list[Clip]:
    """``count`` clips chosen by ``choose_episodes`` from a numpy ``Trajectory``."""
    model = mujoco.MjModel.from_xml_path(str(scene_path(env_cfg)))
    targets = np.asarray(traj.target)
    sides = half_planes(model, targets)
    steps = np.asarray(traj.steps).astype(int)
    q = np.asarray(traj.joint_angles)
    return [Clip(index=i, joint_angles=q[: steps[i] + 1, i], target=targets[i],
                 success=bool(success[i]), final_distance=float(final_distance[i]),
                 half_plane=str(sides[i]))
            for i in choose_episodes(success, sides, count)]


# --- drawing (needs OpenGL; runs in the child process) --------------------------------------
class Replayer:
    """Draws the scene with the arm at given actuated angles and the target disc placed."""

    def __init__(self, env_cfg: EnvConfig, size: tuple[int, int] = FRAME_SIZE):
        self.model = mujoco.MjModel.from_xml_path(str(scene_path(env_cfg)))
        self.data = mujoco.MjData(self.model)

        def qpos_index(names):
            return np.array([self.model.jnt_qposadr[mujoco.mj_name2id(
                self.model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names], dtype=int)

        self.actuated = qpos_index(env_cfg.actuated_joints)
        self.data.qpos[qpos_index(env_cfg.held_joints)] = env_cfg.held_positions
        cam = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
        self.camera = CAMERA if cam >= 0 else -1
        try:
            self.renderer = mujoco.Renderer(self.model, height=size[1], width=size[0])
        except Exception as err:  # MuJoCo raises FatalError, ImportError or others per backend
            raise RenderError(f"no OpenGL context (MUJOCO_GL="
                              f"{os.environ.get('MUJOCO_GL', '')!r}): "
                              f"{first_line(err, typed=True)}; {INSTALL_HINT}") from err

    def frame(self, joint_angles: np.ndarray, target: np.ndarray) -> np.ndarray:
        """RGB picture (height, width, 3) of the arm at ``joint_angles`` reaching ``target``."""
        self.data.qpos[self.actuated] = joint_angles
        self.data.mocap_pos[0] = target
        mujoco.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


def _font(size: int = 13):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def _caption(image, lines: Sequence[str], corner: str = "top"):
    from PIL import ImageDraw

    draw = ImageDraw.Draw(image)
    font = _font()
    y = 4 if corner == "top" else image.height - 18 * len(lines) - 2
    for line in lines:
        box = draw.textbbox((6, y), line, font=font)
        draw.rectangle((box[0] - 3, box[1] - 2, box[2] + 3, box[3] + 2), fill=(255, 255, 255))
        draw.text((6, y), line, fill=(20, 20, 20), font=font)
        y += 18
    return image


def describe(clip: Clip, dt: float) -> str:
    """One-line caption of a clip: index, half plane and outcome."""
    steps = len(clip.joint_angles) - 1
    outcome = (f"arrived in {steps * dt:.2f} s" if clip.success
               else f"missed by {100 * clip.final_distance:.1f} cm")
    return f"episode {clip.index}, {clip.half_plane} half plane: {outcome}"


def filmstrip(replayer: Replayer, clip: Clip, dt: float, frames: int = FILMSTRIP_FRAMES):
    """One row of ``frames`` pictures from the start to the end of ``clip`` (a PIL image)."""
    from PIL import Image

    steps = len(clip.joint_angles) - 1
    times = np.unique(np.round(np.linspace(0, steps, frames)).astype(int))
    width, height = FRAME_SIZE
    gap = 4
    strip = Image.new("RGB", (len(times) * (width + gap) - gap, height), (255, 255, 255))
    for k, t in enumerate(times):
        picture = Image.fromarray(replayer.frame(clip.joint_angles[t], clip.target))
        captions = [describe(clip, dt)] if k == 0 else []
        _caption(picture, captions)
        _caption(picture, [f"t = {t * dt:.2f} s"], corner="bottom")
        strip.paste(picture, (k * (width + gap), 0))
    return strip


def stack(images, gap: int = 6):
    """Images one above the other on white."""
    from PIL import Image

    width = max(im.width for im in images)
    sheet = Image.new("RGB", (width, sum(im.height for im in images) + gap * (len(images) - 1)),
                      (255, 255, 255))
    y = 0
    for im in images:
        sheet.paste(im, (0, y))
        y += im.height + gap
    return sheet


def animation(replayer: Replayer, clips: Sequence[Clip], dt: float, path: Path) -> Path:
    """A GIF of ``clips`` one after the other, in real time."""
    from PIL import Image

    frames, durations = [], []
    frame_ms = int(round(1000 * GIF_FRAME_STEPS * dt))
    for clip in clips:
        steps = len(clip.joint_angles) - 1
        times = list(range(0, steps, GIF_FRAME_STEPS)) + [steps]
        for t in times:
            picture = Image.fromarray(replayer.frame(clip.joint_angles[t], clip.target))
            _caption(picture, [describe(clip, dt)])
            _caption(picture, [f"t = {t * dt:.2f} s"], corner="bottom")
            frames.append(picture)
            durations.append(frame_ms)
        durations[-1] = int(1000 * GIF_HOLD_SECONDS)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=durations, loop=0)
    return path


def render_clips(env_cfg: EnvConfig, clips: Sequence[Clip], out_dir: Path,
                 gif_episodes: int = 2) -> list[Path]:
    """Write ``filmstrip_<index>.png`` per clip, ``filmstrips.png`` with all of them, and
    ``episodes.gif`` of the first ``gif_episodes`` clips into ``out_dir``. Needs OpenGL."""
    if not clips:
        raise RenderError("no episodes to render")
    out_dir.mkdir(parents=True, exist_ok=True)
    replayer = Replayer(env_cfg)
    dt = env_cfg.control_dt
    written = []
    try:
        strips = []
        for clip in clips:
            strip = filmstrip(replayer, clip, dt)
            path = out_dir / f"filmstrip_{clip.index}.png"
            strip.save(path)
            strips.append(strip)
            written.append(path)
        path = out_dir / "filmstrips.png"
        stack(strips).save(path)
        written.append(path)
        written.append(animation(replayer, clips[:gif_episodes], dt, out_dir / "episodes.gif"))
    finally:
        replayer.close()
    return written


# --- the child process and its parent side --------------------------------------------------
def child_environment(gl: str | None = None) -> dict[str, str]:
    """Environment of the drawing process: MUJOCO_GL chosen, JAX kept off the accelerator."""
    env = dict(os.environ)
    env["MUJOCO_GL"] = gl or os.environ.get("MUJOCO_GL") or DEFAULT_GL
    env["JAX_PLATFORMS"] = "cpu"  # the child draws with OpenGL; JAX must not claim the GPU
    return env


_PROBE = ("import mujoco; r = mujoco.Renderer(mujoco.MjModel.from_xml_string("
          "'<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>'), 8, 8); r.close()")


def check_gl(gl: str | None = None, timeout: float = 120.0) -> None:
    """Raise RenderError unless MuJoCo can open an off-screen context (a second or two)."""
    env = child_environment(gl)
    result = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                            text=True, timeout=timeout)
    if result.returncode != 0:
        raise RenderError(f"MuJoCo cannot render off-screen with MUJOCO_GL={env['MUJOCO_GL']!r} "
                          f"({_last_line(result.stderr)}); {INSTALL_HINT}")


def render(env_cfg: EnvConfig, clips: Sequence[Clip], out_dir: str | Path,
           gl: str | None = None, timeout: float = 600.0) -> list[Path]:
    """``render_clips`` in a child process with ``MUJOCO_GL`` set; returns the files written."""
    out_dir = Path(out_dir)
    with tempfile.TemporaryDirectory(prefix="mjx_ur5_render_") as tmp:
        tmp = Path(tmp)
        (tmp / "env.json").write_text(json.dumps(dataclasses.asdict(env_cfg)))
        (tmp / "clips.json").write_text(json.dumps([
            {"index": c.index, "target": np.asarray(c.target).tolist(), "success": c.success,
             "final_distance": c.final_distance, "half_plane": c.half_plane} for c in clips]))
        np.savez(tmp / "angles.npz", *[np.asarray(c.joint_angles) for c in clips])
        result = subprocess.run(
            [sys.executable, "-m", "mjx_ur5.evaluation.render", str(tmp), str(out_dir)],
            env=child_environment(gl), capture_output=True, text=True, timeout=timeout)
        if result.returncode != 0:
            raise RenderError(f"rendering failed: {_last_line(result.stderr)}")
        return [Path(p) for p in json.loads((tmp / "written.json").read_text())]


def _child_main(tmp: Path, out_dir: Path) -> int:
    fields = json.loads((tmp / "env.json").read_text())
    env_cfg = EnvConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
    meta = json.loads((tmp / "clips.json").read_text())
    with np.load(tmp / "angles.npz") as angles:
        clips = [Clip(index=m["index"], joint_angles=angles[f"arr_{i}"],
                      target=np.asarray(m["target"]), success=m["success"],
                      final_distance=m["final_distance"], half_plane=m["half_plane"])
                 for i, m in enumerate(meta)]
    try:
        written = render_clips(env_cfg, clips, out_dir)
    except (RenderError, OSError) as err:
        print(first_line(err, typed=True), file=sys.stderr)
        return 1
    # A file, not stdout: importing MuJoCo's MJX prints there.
    (tmp / "written.json").write_text(json.dumps([str(p) for p in written]))
    return 0


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else "no error message"


if __name__ == "__main__":
    sys.exit(_child_main(Path(sys.argv[1]), Path(sys.argv[2])))
