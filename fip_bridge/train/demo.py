"""``fip-bridge demo`` (until the server lands): one clip through the whole data path.

Imports a motion clip, retargets it onto SMPL-24, poses the subject's own skeleton,
synthesises and corrupts the six IMUs exactly as the dataset builder does, prints a summary
and writes ``demo.png`` (skeleton snapshots, acceleration and orientation error per
sensor) and ``demo.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..body import joints as J
from ..body import rotations as R
from ..motion.files import load_motions
from .dataset import ClipProcessor

DEFAULT_CLIP = ("cmu-bvh.tar.xz", "02_01")


def _default_source() -> tuple[str, str | None]:
    from ..cli import DEFAULT_MOCAP
    path = DEFAULT_MOCAP / DEFAULT_CLIP[0]
    if not path.is_file():
        raise FileNotFoundError(f"no --source given and {path} is missing")
    return str(path), DEFAULT_CLIP[1]


def run_demo(source: str | None, out: str) -> int:
    path, want = (source, None) if source else _default_source()
    src = next((m for m in load_motions([path]) if want is None or m.name == want), None)
    if src is None:
        raise FileNotFoundError(f"no clip {want or ''} in {path}")
    proc = ClipProcessor(bodies=0, seed=0, joint_map=None)
    _, seqs, fid = proc(src)
    seq = seqs[0]
    acc = np.linalg.norm(seq["imu_acc"], axis=-1)
    summary = {
        "clip": src.name, "corpus": src.meta.get("corpus"), "source_fps": src.fps,
        "frames_60hz": int(len(seq["imu_acc"])),
        "measurements_sex_height_arm_leg": [round(float(x), 3) for x in seq["measurements"]],
        "retarget_fidelity": fid,
        "acc_magnitude_p50_p99": {s: [round(float(np.percentile(acc[:, i], q)), 2) for q in (50, 99)]
                                  for i, s in enumerate(J.SENSOR_SITES)},
    }
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "demo.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    if _plot(seq, src.name, out_dir / "demo.png"):
        print(f"wrote {out_dir / 'demo.png'} and {out_dir / 'demo.json'}")
    return 0


def _plot(seq: dict, name: str, png: Path) -> bool:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install 'fip-bridge[train]'): no plot")
        return False
    pos, t = seq["joint_pos"], np.arange(len(seq["imu_acc"])) / 60.0
    fig = plt.figure(figsize=(13, 7.5))
    ax = fig.add_subplot(2, 2, (1, 3))
    for k, f in enumerate(np.linspace(0, len(pos) - 1, 6).astype(int)):
        p = pos[f] - pos[0, 0] * np.array([1, 0, 1])
        for j, par in enumerate(J.PARENTS[1:], start=1):
            ax.plot(p[[par, j], 2], p[[par, j], 1], color=plt.cm.viridis(k / 5), lw=2)
    ax.set(aspect="equal", xlabel="forward Z (m)", ylabel="up Y (m)",
           title=f"{name}: retargeted SMPL-24 skeleton, 6 snapshots (side view)")
    ax2 = fig.add_subplot(2, 2, 2)
    for i, s in enumerate(J.SENSOR_SITES):
        ax2.plot(t, np.linalg.norm(seq["imu_acc"][:, i], axis=-1), lw=0.8, label=s)
    ax2.set(xlabel="time (s)", ylabel="|acc| (m/s², gravity-free)", title="synthetic accelerometers")
    ax2.legend(fontsize=7, ncol=3)
    ax3 = fig.add_subplot(2, 2, 4)
    clean = torch.as_tensor(seq["global_rot"][:, list(J.SENSOR_SEGMENT)])
    err = R.rotation_angle(R.quat_to_matrix(clean), R.quat_to_matrix(torch.as_tensor(seq["imu_ori"])))
    for i, s in enumerate(J.SENSOR_SITES):
        ax3.plot(t, np.degrees(err[:, i].numpy()), lw=0.8, label=s)
    ax3.set(xlabel="time (s)", ylabel="deg", title="sensor orientation error (corruption model)")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return True
