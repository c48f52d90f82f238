"""Hand-eye calibration sequences: the drone on a tripod in front of a checkerboard.

The paper (Section 3.3, Figure 8) moves the tripod through 1-2-1-3-1 and then 4-5-4-6-4 with
the optical axis kept on the board, holding still at each numbered pose. Figure 8's exact
poses are not published; we use (rig attitude, degrees, body Euler Z-Y-X in the nav frame):

    1 = level               2 = yaw +A_yaw          3 = yaw -A_yaw
    4 = roll +A_roll        5 = roll +A_roll, pitch +A_pitch      6 = roll +A_roll, pitch -A_pitch

so 1-2-1-3-1 pans about the vertical, 1 -> 4 rolls and 4-5-4-6-4 tilts: three distinct
rotation axes (hand-eye needs at least two). Defaults A_yaw = 20, A_roll = 15, A_pitch = 15 deg
keep an upright board inside the Tello's 55 x 43 deg field of view. At every pose the
camera's optical axis passes through the board centre at ``distance_m`` (the tripod is
moved, as in the paper).

World frame (scenes): x forward, y left, z up; the board stands upright at
``board_centre_m`` facing -x (toward the drone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

from mirrorbench.calib.board import Checkerboard
from mirrorbench.calib.imu import R_WORLD_NAV, TelloImuModel, euler_to_R, simulate_imu
from mirrorbench.errors import InputError
from mirrorbench.optics.mirror import CameraMount
from mirrorbench.transforms import apply_T, inv_T, make_T

#: The paper's pose order.
PAPER_ORDER = (1, 2, 1, 3, 1, 4, 5, 4, 6, 4)

#: Plane frame (x right, y up, z out of the face) of an upright board facing -x:
#: plane x = world -y (right as seen by the drone), plane y = world z, plane z = world -x.
R_WORLD_BOARD_UPRIGHT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def paper_poses(yaw_deg: float = 20.0, roll_deg: float = 15.0, pitch_deg: float = 15.0) -> dict:
    """The six numbered rig attitudes {k: (roll, pitch, yaw) degrees}."""
    return {1: (0.0, 0.0, 0.0), 2: (0.0, 0.0, yaw_deg), 3: (0.0, 0.0, -yaw_deg),
            4: (roll_deg, 0.0, 0.0), 5: (roll_deg, pitch_deg, 0.0), 6: (roll_deg, -pitch_deg, 0.0)}


@dataclass(frozen=True)
class SequenceConfig:
    """What a simulated calibration session looks like.

    ``order``: the numbered poses visited (``PAPER_ORDER``); ``repeats`` runs it that many
    times (more motions). ``hold_s`` / ``motion_s``: stationary hold and transition durations
    (s), the transition a cosine ease (speed 0 at both ends, as a hand-moved tripod).
    ``jitter_deg``: per-hold random offset of each pose (1 sigma) so repeats are not identical.
    """

    mount_true: CameraMount = CameraMount(tilt_down_deg=10.7, roll_deg=0.5)
    mount_nominal: CameraMount = CameraMount()
    board: Checkerboard = Checkerboard()
    board_centre_m: tuple = (0.0, 0.0, 1.2)
    distance_m: float = 0.8
    amplitudes_deg: tuple = (20.0, 15.0, 15.0)  # yaw, roll, pitch
    order: tuple = PAPER_ORDER
    repeats: int = 1
    hold_s: float = 3.0
    motion_s: float = 2.0
    jitter_deg: float = 0.0
    imu: TelloImuModel = field(default_factory=TelloImuModel)
    heading_deg: float = 0.0  # nav-frame heading offset (the nav frame is set at power-on)

    def __post_init__(self):
        bad = [k for k in self.order if k not in (1, 2, 3, 4, 5, 6)]
        if bad or len(self.order) < 1:
            raise InputError(f"sequence order {self.order}: poses must be numbers 1..6")
        if self.repeats < 1 or self.hold_s <= 0 or self.motion_s <= 0 or self.distance_m <= 0:
            raise InputError("sequence: repeats >= 1, hold_s > 0, motion_s > 0, distance_m > 0 required")


@dataclass
class CalibrationSequence:
    """A simulated session: the timeline of true poses, the IMU stream and the image moments.

    ``T_world_body`` (N, 4, 4) at the IMU sample times ``times_s``; ``holds``: one dict per
    stationary hold with ``pose`` (its number), ``t_start_s``, ``t_stop_s``, ``t_image_s`` and
    ``T_world_body``; ``imu``: the DataFrame a Tello would stream; ``T_body_cam_true``.
    """

    config: SequenceConfig
    times_s: np.ndarray
    T_world_body: np.ndarray
    holds: list
    imu: pd.DataFrame
    T_world_board: np.ndarray

    @property
    def T_body_cam_true(self) -> np.ndarray:
        return self.config.mount_true.T_body_cam

    @property
    def T_body_cam_nominal(self) -> np.ndarray:
        return self.config.mount_nominal.T_body_cam

    def T_cam_board(self, k: int) -> np.ndarray:
        """True board pose in the camera at hold ``k``."""
        return inv_T(self.holds[k]["T_world_body"] @ self.T_body_cam_true) @ self.T_world_board


def _aim_body(R_world_body: np.ndarray, T_body_cam: np.ndarray, target_w: np.ndarray, dist: float) -> np.ndarray:
    """T_world_body with attitude ``R_world_body`` whose camera axis hits ``target_w`` at ``dist``."""
    R_world_cam = R_world_body @ T_body_cam[:3, :3]
    lens_w = target_w - dist * R_world_cam[:, 2]
    return make_T(R_world_body, lens_w - R_world_body @ T_body_cam[:3, 3])


def generate_sequence(cfg: SequenceConfig = SequenceConfig(), seed: int = 0) -> CalibrationSequence:
    """Simulate the tripod session: true poses at the IMU rate, the IMU stream, the holds."""
    rng = np.random.default_rng(seed)
    poses = paper_poses(yaw_deg=cfg.amplitudes_deg[0], roll_deg=cfg.amplitudes_deg[1],
                        pitch_deg=cfg.amplitudes_deg[2])
    R_world_nav = R_WORLD_NAV @ euler_to_R(0.0, 0.0, cfg.heading_deg).T  # nav set at heading
    target = np.asarray(cfg.board_centre_m, float)
    T_bc = cfg.mount_true.T_body_cam
    order = list(cfg.order) * cfg.repeats
    keys = []
    for k in order:
        roll, pitch, yaw = poses[k]
        j = rng.normal(0.0, cfg.jitter_deg, 3) if cfg.jitter_deg > 0 else np.zeros(3)
        R_nav_body = euler_to_R(roll + j[0], pitch + j[1], yaw + cfg.heading_deg + j[2])
        keys.append(_aim_body(R_world_nav @ R_nav_body, T_bc, target, cfg.distance_m))
    dt = 1.0 / cfg.imu.rate_hz
    seg = cfg.hold_s + cfg.motion_s
    total = len(keys) * cfg.hold_s + (len(keys) - 1) * cfg.motion_s
    times = np.arange(0.0, total + 1e-9, dt)
    T_wb = np.empty((len(times), 4, 4))
    moving: dict[int, tuple[list, list]] = {}  # segment -> (sample rows, ease fractions)
    for i, t in enumerate(times):
        s = min(int(t // seg), len(keys) - 1)
        u = t - s * seg
        if u <= cfg.hold_s or s == len(keys) - 1:
            T_wb[i] = keys[s]
            continue
        rows, fracs = moving.setdefault(s, ([], []))
        rows.append(i)
        fracs.append(0.5 - 0.5 * math.cos(math.pi * (u - cfg.hold_s) / cfg.motion_s))  # cosine ease
    for s, (rows, fracs) in moving.items():  # one slerp per motion (scipy's per-call cost)
        A, B = keys[s], keys[s + 1]
        a = np.asarray(fracs)[:, None]
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]])))
        T_wb[rows] = np.eye(4)
        T_wb[rows, :3, :3] = slerp(a[:, 0]).as_matrix()
        T_wb[rows, :3, 3] = (1 - a) * A[:3, 3] + a * B[:3, 3]
    holds = []
    for s, (k, T) in enumerate(zip(order, keys)):
        t0 = s * seg
        holds.append({"index": s, "pose": k, "t_start_s": t0, "t_stop_s": t0 + cfg.hold_s,
                      "t_image_s": t0 + 0.5 * cfg.hold_s, "T_world_body": T})
    R_nav_body = np.einsum("ij,njk->nik", R_world_nav.T, T_wb[:, :3, :3])
    imu = simulate_imu(times, R_nav_body, cfg.imu, seed=seed + 1)
    T_world_board = make_T(R_WORLD_BOARD_UPRIGHT, target)
    return CalibrationSequence(cfg, times, T_wb, holds, imu, T_world_board)


def project_board(seq: CalibrationSequence, camera, k: int) -> np.ndarray:
    """Board corners (N, 2) px at hold ``k`` by ``CameraModel.project`` (no renderer)."""
    P = apply_T(seq.T_cam_board(k), seq.config.board.corners())
    return camera.project(P)
