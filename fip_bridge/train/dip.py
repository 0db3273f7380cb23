"""DIP-IMU recordings (Huang et al. 2018) as evaluation sequences with real sensors.

A recording is a Python 2 pickle (read with ``latin1``) of a dict: ``imu_ori (T, 17, 3, 3)``
and ``imu_acc (T, 17, 3)`` (calibrated: global frame, gravity-free, m/s^2), ``gt (T, 72)``
SMPL axis-angle poses (no translation), at 60 Hz. It is read with the restricted
unpickler of ``fip_bridge.body.smpl`` (numpy arrays only; a pickle naming any other callable
is refused). DIP's 17 sensors are, in order: head, sternum, pelvis, left/right shoulder,
left/right upper arm, left/right forearm, left/right thigh, left/right shin, left/right
foot, left/right hand. FIP's six (left forearm, right forearm, left shin, right shin, head,
pelvis) are DIP indices ``(7, 8, 11, 12, 0, 2)``, as TransPose/PIP use them.

Dropouts (NaN) are filled from the nearest valid frame of the same sensor up to
``FILL_FRAMES`` away, the first and last ``TRIM_FRAMES`` frames are cut (the peers' recipe);
a recording with NaN left is refused. Ground truth joints come from the user's SMPL model
(mean shape: DIP gives no betas) or, without one, the body table's mean T-pose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..body import rotations as R
from ..body.shapes import BodyTable
from ..body.smpl import SmplModel, safe_pickle_load
from ..imu.normalization import normalize, root_sensor
from .sequence import EvalSequence

DIP_SENSORS: tuple[int, ...] = (7, 8, 11, 12, 0, 2)  # -> FIP's sensor order (pelvis last)
DIP_NUM_SENSORS = 17
DIP_FPS = 60.0
FILL_FRAMES = 4
TRIM_FRAMES = 6
MAX_BYTES = 512 * 1024 * 1024


def read_dip(path: str | Path) -> dict[str, np.ndarray]:
    """The recording's arrays, shape-checked: ``ori (T, 6, 3, 3)``, ``acc (T, 6, 3)`` in
    FIP's sensor order, ``pose (T, 24, 3)`` axis-angle; NaN still in place."""
    path = Path(path)
    if path.stat().st_size > MAX_BYTES:
        raise ValueError(f"{path}: larger than {MAX_BYTES >> 20} MiB, not a DIP recording")
    d = safe_pickle_load(path)
    if not isinstance(d, dict) or not {"imu_ori", "imu_acc", "gt"} <= set(d):
        raise ValueError(f"{path}: not a DIP-IMU recording (needs imu_ori, imu_acc, gt)")
    ori, acc, gt = (np.asarray(d[k], dtype=np.float64) for k in ("imu_ori", "imu_acc", "gt"))
    t = ori.shape[0]
    if (ori.shape != (t, DIP_NUM_SENSORS, 3, 3) or acc.shape != (t, DIP_NUM_SENSORS, 3)
            or gt.shape != (t, 72)):
        raise ValueError(f"{path}: expected imu_ori (T, 17, 3, 3), imu_acc (T, 17, 3), gt (T, 72); "
                         f"got {ori.shape}, {acc.shape}, {gt.shape}")
    sel = list(DIP_SENSORS)
    return {"ori": ori[:, sel], "acc": acc[:, sel], "pose": gt.reshape(t, 24, 3)}


def fill_dropouts(ori: np.ndarray, acc: np.ndarray, reach: int = FILL_FRAMES):
    """Per sensor, a frame with any NaN takes the nearest valid frame's values (earlier one
    on a tie) within ``reach`` frames; farther gaps stay NaN."""
    ori, acc = ori.copy(), acc.copy()
    bad = ~(np.isfinite(ori).all((-1, -2)) & np.isfinite(acc).all(-1))  # (T, 6)
    t = len(bad)
    for s in range(bad.shape[1]):
        for f in np.flatnonzero(bad[:, s]):
            for d in range(1, reach + 1):
                src = next((g for g in (f - d, f + d) if 0 <= g < t and not bad[g, s]), None)
                if src is not None:
                    ori[f, s], acc[f, s] = ori[src, s], acc[src, s]
                    break
    return ori, acc


def load_dip(path: str | Path, smpl: SmplModel | None = None, table: BodyTable | None = None,
             sex: float | None = None) -> EvalSequence:
    """One recording as an :class:`EvalSequence` (corpus ``dip-imu``). ``sex`` (0/1) when
    known; otherwise that of the table body nearest in height, arm and leg."""
    path = Path(path)
    d = read_dip(path)
    ori, acc = fill_dropouts(d["ori"], d["acc"])
    sl = slice(TRIM_FRAMES, len(ori) - TRIM_FRAMES)
    ori, acc, pose = ori[sl], acc[sl], d["pose"][sl]
    if len(ori) < 2 or not (np.isfinite(ori).all() and np.isfinite(acc).all()
                            and np.isfinite(pose).all()):
        raise ValueError(f"{path}: too many missing sensor frames (NaN after filling)")
    if smpl is not None:
        rest = smpl.rest_joints()
    else:
        from ..motion.retarget import canonical_tpose
        rest = canonical_tpose()
    rest = (rest - rest[0]).float()
    from ..body.shapes import measurements_from_joints
    table = table or BodyTable.load()
    meas = measurements_from_joints(rest.double(), torch.tensor(0.0, dtype=torch.float64))
    if sex is None:
        sex = float(table.measurements[int(np.abs(table.measurements[:, 1:].numpy()
                                                  - meas[1:].numpy()).sum(-1).argmin()), 0])
    meas[0] = float(sex)
    ori_t = R.orthonormalize(torch.from_numpy(ori)).float()  # DIP's matrices are not exactly orthonormal
    acc_t = torch.from_numpy(acc).float()
    x = normalize(ori_t, acc_t).x
    return EvalSequence(name=f"{path.parent.name}/{path.stem}", corpus="dip-imu", imu_norm=x,
                        gt_local=R.axis_angle_to_matrix(torch.from_numpy(pose)).float(),
                        rest_joints=rest, measurements=meas.float(), body=-1,
                        imu_root=root_sensor(ori_t, acc_t))
