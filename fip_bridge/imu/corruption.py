"""A seeded model of what real, calibrated IMUs get wrong, applied to clean synthetic IMUs.

Training and evaluation both use it (on by default) so the network never learns to trust
perfect inputs. It simulates the live pipeline rather than adding noise ad hoc:

- each IMU is strapped on with a constant mounting rotation ``M`` (sensor-to-segment);
- the live T-pose calibration (``shared/docs/fip-reference.md``, Calibration) estimates
  sensor-to-bone from a T-pose that the performer holds only approximately, off the
  template by ``P`` per segment. That cancels ``M`` exactly and leaves ``P^T``: the
  residual calibration error, a constant per-sensor rotation of a few degrees, random
  axis. It also subtracts the accelerometer offset seen in the T-pose;
- each IMU's own fusion drifts in heading (yaw about world Y: an offset, a constant rate
  and a random walk) and jitters a little (white rotation noise);
- the accelerometer has a constant bias in the sensor frame and white noise, and the
  fusion's tilt error leaks gravity into the gravity-free acceleration.

With ``E(t)`` the world-side fusion error (heading then noise) and ``R`` the clean segment
rotation, the outputs are (calibrated; ``C = P^T``, otherwise ``C = M``):

    ori' = E R C
    acc' = E a + (E g - g) + E R M b - [P M b if calibrated] + noise

``g = (0, 9.81, 0)``: the accelerometer measures ``a + g`` in its frame and the system
subtracts ``g`` after rotating by its own (erroneous) orientation estimate.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from ..body.joints import NUM_SENSORS
from ..body.rotations import axis_angle_to_matrix
from .synthesis import check_imu

Tensor = torch.Tensor


@dataclass(frozen=True)
class CorruptionConfig:
    """Error magnitudes. Angles are RMS rotation angles (random axis) unless noted.

    A rotation "of RMS angle d" is drawn as a rotation vector with i.i.d. N(0, d^2/3)
    components: a uniformly random axis, mean angle ``d * sqrt(8 / (3 pi)) ~ 0.92 d``.
    """

    fps: float = 60.0
    # Strap-on IMUs sit 5-15 deg off the bone's axes (straps, limb shape). Only visible
    # uncalibrated; calibrated it sets the bias direction (calibration cancels it).
    mounting_deg: float = 10.0
    # Simulate the live T-pose calibration (it cancels the mounting error and the T-pose
    # accelerometer offset, leaving the residuals below).
    calibrate: bool = True
    # How far each segment is from the template T-pose while calibrating: people hold a
    # T-pose to within a few degrees per limb, which becomes the constant residual error.
    calibration_pose_deg: float = 3.0
    # Heading at the clip's start (drift since calibration), std: clips begin some time
    # after calibration, so the heading is already slightly off.
    heading_init_deg: float = 1.0
    # Constant yaw drift rate, std, deg/min: 6-axis fusion has no heading reference, and a
    # residual gyro z-bias of ~0.01-0.03 deg/s after on-line bias estimation is ~1 deg/min.
    heading_rate_deg_per_min: float = 1.0
    # Heading random walk, std after one minute: bias wander with temperature and, for
    # 9-axis fusion, indoor magnetic disturbances (far above the gyro's own angle random
    # walk of ~0.05 deg/sqrt(min)). With the rate: ~2 deg std after a minute.
    heading_walk_deg_per_sqrt_min: float = 1.5
    # White orientation jitter per frame: AHRS outputs are smooth to a few tenths of a
    # degree frame to frame (datasheets quote 0.2-0.5 deg static roll/pitch accuracy).
    ori_noise_deg: float = 0.3
    # Accelerometer white noise per axis, m/s^2: the chip's noise (~150-300 ug/sqrt(Hz),
    # ~0.03 m/s^2 at 60 Hz) plus strap and soft-tissue wobble on a moving limb.
    acc_noise: float = 0.15
    # Constant accelerometer bias per axis (sensor frame), m/s^2: zero-g offset of a
    # factory-trimmed consumer MEMS part is ~10-20 mg. Calibration removes it at the
    # T-pose orientation only; rotating the sensor exposes the rest.
    acc_bias: float = 0.1
    # Gravity, m/s^2, for the tilt-error leak (1 deg of tilt leaks ~0.17 m/s^2).
    gravity: float = 9.81

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "calibrate":
                continue
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"CorruptionConfig.{f.name} must be finite and >= 0, got {v}")
        if self.fps <= 0:
            raise ValueError(f"CorruptionConfig.fps must be positive, got {self.fps}")

    @classmethod
    def off(cls, fps: float = 60.0) -> "CorruptionConfig":
        """No corruption at all: :func:`corrupt` returns its inputs unchanged."""
        return cls(fps=fps, mounting_deg=0.0, calibrate=False, calibration_pose_deg=0.0,
                   heading_init_deg=0.0, heading_rate_deg_per_min=0.0,
                   heading_walk_deg_per_sqrt_min=0.0, ori_noise_deg=0.0, acc_noise=0.0,
                   acc_bias=0.0)

    @property
    def body_error_deg(self) -> float:
        """RMS angle of the constant per-sensor rotation that reaches the output."""
        return self.calibration_pose_deg if self.calibrate else self.mounting_deg

    def heading_std_deg(self, seconds: float) -> float:
        """Std of the heading error ``seconds`` after the clip starts."""
        minutes = seconds / 60.0
        return math.sqrt(self.heading_init_deg ** 2
                         + (self.heading_rate_deg_per_min * minutes) ** 2
                         + self.heading_walk_deg_per_sqrt_min ** 2 * minutes)


def _random_rotation(rotvec_unit: Tensor, rms_deg: float) -> Tensor:
    """Rotation matrices from standard-normal rotation vectors, scaled to an RMS angle."""
    return axis_angle_to_matrix(rotvec_unit * (math.radians(rms_deg) / math.sqrt(3.0)))


def _yaw(angle: Tensor) -> Tensor:
    z = torch.zeros_like(angle)
    return axis_angle_to_matrix(torch.stack((z, angle, z), dim=-1))


def corrupt(ori: Tensor, acc: Tensor, config: CorruptionConfig | None = None,
            generator: torch.Generator | int | None = None) -> tuple[Tensor, Tensor]:
    """Corrupt clean IMUs ``ori (..., T, 6, 3, 3)`` and ``acc (..., T, 6, 3)`` (global frame).

    ``config`` defaults to ``CorruptionConfig()`` (on). ``generator`` is a CPU
    ``torch.Generator`` or an int seed (None: torch's global RNG); for a given seed the
    output is bit-identical. Every leading batch element gets its own independent errors.
    All random numbers are drawn whatever the magnitudes, so changing one magnitude keeps
    the other errors' draws. Returns ``(ori', acc')``, same shapes and dtype.
    """
    cfg = CorruptionConfig() if config is None else config
    check_imu(ori, acc, time_axis=True)
    if isinstance(generator, int):
        generator = torch.Generator().manual_seed(generator)

    batch, T, S = tuple(ori.shape[:-4]), ori.shape[-4], NUM_SENSORS
    dt = torch.float32 if ori.dtype not in (torch.float32, torch.float64) else ori.dtype

    def draw(*shape: int) -> Tensor:
        # CPU draws in a fixed order keep a seed's output identical on any device.
        return torch.randn(batch + shape, generator=generator, dtype=dt).to(ori.device)

    # Fixed draw order (do not reorder: it would change every seeded dataset).
    u_mount, u_pose = draw(S, 3), draw(S, 3)
    u_h0, u_rate, u_walk = draw(S), draw(S), draw(T, S)
    u_noise, u_bias, u_acc = draw(T, S, 3), draw(S, 3), draw(T, S, 3)

    out_ori, out_acc = ori, acc

    # Body side: the constant rotation between the segment and the reported orientation.
    mount = _random_rotation(u_mount, cfg.mounting_deg)[..., None, :, :, :]  # (..., 1, S, 3, 3)
    pose = _random_rotation(u_pose, cfg.calibration_pose_deg)[..., None, :, :, :]
    if cfg.body_error_deg > 0:
        body = pose.transpose(-1, -2) if cfg.calibrate else mount
        out_ori = out_ori @ body

    # World side: each IMU's fusion error, heading (offset + rate + walk) then jitter.
    world = None
    heading_on = (cfg.heading_init_deg > 0 or cfg.heading_rate_deg_per_min > 0
                  or cfg.heading_walk_deg_per_sqrt_min > 0)
    if heading_on:
        minutes = torch.arange(T, dtype=dt, device=ori.device) / (60.0 * cfg.fps)
        step = math.radians(cfg.heading_walk_deg_per_sqrt_min) / math.sqrt(60.0 * cfg.fps)
        walk = (u_walk * step).cumsum(-2) - u_walk[..., :1, :] * step  # starts at 0
        heading = (math.radians(cfg.heading_init_deg) * u_h0[..., None, :]
                   + math.radians(cfg.heading_rate_deg_per_min) * u_rate[..., None, :]
                   * minutes[:, None] + walk)
        world = _yaw(heading)
    if cfg.ori_noise_deg > 0:
        jitter = _random_rotation(u_noise, cfg.ori_noise_deg)
        world = jitter if world is None else world @ jitter
    if world is not None:
        out_ori = world @ out_ori
        g = acc.new_tensor((0.0, cfg.gravity, 0.0))
        # E a + (E g - g): the gravity leak, computed apart to keep small a precise.
        out_acc = ((world @ out_acc[..., None]) + (world @ g[:, None] - g[:, None]))[..., 0]

    if cfg.acc_bias > 0:
        b = (u_bias * cfg.acc_bias)[..., None, :, :, None]  # (..., 1, S, 3, 1)
        imu = ori @ mount  # the IMU housing's true orientation
        bias = imu @ b if world is None else world @ imu @ b
        if cfg.calibrate:  # the T-pose offset: segments at P, fusion error zero
            bias = bias - pose @ mount @ b
        out_acc = out_acc + bias[..., 0]
    if cfg.acc_noise > 0:
        out_acc = out_acc + u_acc * cfg.acc_noise
    return out_ori, out_acc
