"""ASF/AMC importer, file walking and archives, and the CMU corpus."""

from __future__ import annotations

import io
import tarfile
from pathlib import Path

import numpy as np
import pytest

from fip_bridge.motion.asf_amc import load_amc, load_asf
from fip_bridge.motion.bvh import load_bvh
from fip_bridge.motion.files import guess_meta, iter_motion_files, load_motions
from fip_bridge.motion.source import MotionFormatError
from motion_fixtures import MOCAP, rx, ry, rz, source_fk as fk


CHAIN = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 90 0 0 0 90 0
0 0 0 10 20 30 40 50 60
"""
S = 0.0254 / 0.45  # CMU's length unit in metres

ASF = """# a small Acclaim skeleton
:version 1.10
:name test
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
  free text, with words like begin and end
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name lfemur
     direction 0 -1 0
     length 17
     axis 0 0 0 XYZ
     dof rx ry rz
     limits (-160.0 20.0)
            (-70.0 70.0)
            (-60.0 70.0)
  end
  begin
     id 2
     name spine
     direction 0 2 0
     length 13
     axis 0 0 0 XYZ
     dof rx ry rz
  end
  begin
     id 3
     name lclavicle
     direction 1 0 0
     length 3
     axis 0 0 0 XYZ
  end
  begin
     id 4
     name lhumerus
     direction 1 0 0
     length 8
     axis 0 0 90 XYZ
     dof rx
  end
  begin
     id 5
     name lradius
     direction 1 0 0
     length 6
     axis 0 0 90 XYZ
     dof rx rz
  end
:hierarchy
  begin
    root lfemur spine
    spine lclavicle
    lclavicle lhumerus
    lhumerus lradius
  end
"""

AMC = """#!OML:ASF test.asf
:FULLY-SPECIFIED
:DEGREES
1
root 0 0 0 0 0 0
lfemur 0 0 0
spine 0 0 0
lhumerus 0
lradius 0 0
2
root 1 2 3 0 0 0
lfemur 0 0 0
spine 0 0 0
lhumerus 30
lradius 10 20
3
root 0 0 0 0 0 90
spine 0 0 0
lfemur 0 0 0
lhumerus 0
lradius 0 0
"""


def test_asf_structure_units_and_zero_pose():
    sk = load_asf(ASF)
    assert sk.joint_names == ["root", "lfemur", "spine", "lclavicle", "lhumerus", "lradius"]
    assert sk.parents == [-1, 0, 0, 2, 3, 4]
    assert sk.unit == "inch/0.45" and sk.scale == pytest.approx(S)
    # each joint sits at the end of its parent bone; directions are normalised
    np.testing.assert_allclose(sk.offsets / S, [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 13, 0],
                                                [3, 0, 0], [8, 0, 0]], atol=1e-9)
    assert sorted(sk.end_sites) == [1, 5]
    np.testing.assert_allclose(sk.end_sites[1] / S, [0, -17, 0])
    np.testing.assert_allclose(sk.end_sites[5] / S, [6, 0, 0])
    assert sk.dofs[3] == [] and sk.dofs[5] == ["rx", "rz"]
    np.testing.assert_allclose(sk.axes[4], rz(90), atol=1e-12)


def test_amc_zero_frame_is_the_asf_pose():
    m = load_amc(AMC, load_asf(ASF), name="t")
    assert m.num_frames == 3 and m.fps == 120 and m.name == "t"
    np.testing.assert_allclose(m.local_rot[0], np.broadcast_to(np.eye(3), (6, 3, 3)),
                               atol=1e-7)
    p, _ = fk(m, 0)
    np.testing.assert_allclose(p / S, [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 13, 0],
                                       [3, 13, 0], [11, 13, 0]], atol=1e-5)


def test_amc_axis_and_dof_subset_hand_computed():
    m = load_amc(AMC, load_asf(ASF))
    p, G = fk(m, 1)
    # lhumerus: axis Rz(90) turns its local X into world Y, so rx=30 turns the bone
    # (8, 0, 0) about world Y: to (8 cos30, 0, -8 sin30)
    np.testing.assert_allclose(m.local_rot[1, 4], ry(30), atol=1e-6)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    np.testing.assert_allclose(p[5] / S, [1 + 3 + 8 * c, 2 + 13, 3 - 8 * s], atol=1e-4)
    # lradius: dofs rx then rz, in its axis frame: L = C Rz(20) Rx(10) C^T
    np.testing.assert_allclose(m.local_rot[1, 5], rz(90) @ rz(20) @ rx(10) @ rz(90).T,
                               atol=1e-6)
    np.testing.assert_allclose(m.local_trans[1, 0] / S, [1, 2, 3], atol=1e-5)
    # frame 3 (bones in another order): the root's rz=90 swings the spine to -X
    p, _ = fk(m, 2)
    np.testing.assert_allclose(p[3] / S, [-13, 0, 0], atol=1e-4)


def test_root_order_and_radians():
    asf = ASF.replace("order TX TY TZ RX RY RZ", "order RZ RY RX TX TY TZ")
    asf = asf.replace("angle deg", "angle rad").replace("0 0 90 XYZ", "0 0 1.5707963268 XYZ")
    amc = AMC.replace(":DEGREES\n", "").replace("root 1 2 3 0 0 0", "root 0 0 0 1 2 3")
    amc = amc.replace("root 0 0 0 0 0 90", "root 1.5707963268 0 0 0 0 0")
    amc = amc.replace("lhumerus 30", f"lhumerus {np.pi / 6}")
    amc = amc.replace("lradius 10 20", "lradius 0 0")
    m = load_amc(amc, load_asf(asf))
    np.testing.assert_allclose(m.local_rot[1, 4], ry(30), atol=1e-6)
    np.testing.assert_allclose(m.local_trans[1, 0] / S, [1, 2, 3], atol=1e-5)
    np.testing.assert_allclose(m.local_rot[2, 0], rz(90), atol=1e-6)


def test_crlf_and_explicit_unit():
    a = load_amc(AMC, load_asf(ASF))
    b = load_amc(AMC.replace("\n", "\r\n").encode(), load_asf(ASF.replace("\n", "\r\n"),
                                                                 unit="cm"))
    assert b.meta["unit"] == "cm/0.45"
    np.testing.assert_allclose(b.local_rot, a.local_rot)
    np.testing.assert_allclose(b.offsets / (0.01 / 0.45), a.offsets / S)


def _amc_err(amc, asf=ASF) -> MotionFormatError:
    with pytest.raises(MotionFormatError) as e:
        load_amc(amc, load_asf(asf), path="x.amc")
    return e.value


def test_amc_errors_name_the_line():
    lines = AMC.splitlines()
    e = _amc_err(AMC.replace("lhumerus 30", "lhumeris 30"))
    assert e.line == lines.index("lhumerus 30") + 1 and "unknown bone 'lhumeris'" in e.reason
    e = _amc_err(AMC.replace("lhumerus 30", "lhumerus 30 1"))
    assert e.line == lines.index("lhumerus 30") + 1 and "expected 1 values" in e.reason
    e = _amc_err(AMC.replace("lradius 10 20", "lradius 10 2x0"))
    assert e.line == lines.index("lradius 10 20") + 1 and "2x0" in e.reason
    e = _amc_err(AMC.replace("lradius 10 20", "lradius 10 nan"))
    assert e.line == lines.index("lradius 10 20") + 1 and "NaN" in e.reason
    e = _amc_err(AMC.replace("lhumerus 30", "lclavicle 0"))
    assert "no dof" in e.reason
    e = _amc_err("\n".join(lines[:-2]) + "\n")  # truncated inside the last frame
    assert "lacks lhumerus, lradius" in e.reason and e.line == len(lines) - 1
    assert str(e).startswith(f"x.amc:{e.line}:")


def test_asf_errors_name_the_line():
    with pytest.raises(MotionFormatError) as e:
        load_asf(ASF.replace("lhumerus lradius", "lhumerus lradios"), path="s.asf")
    assert e.value.line == ASF.splitlines().index("    lhumerus lradius") + 1
    with pytest.raises(MotionFormatError, match="unsupported dof 'tx'"):
        load_asf(ASF.replace("dof rx rz", "dof rx tx"))
    with pytest.raises(MotionFormatError, match="without 'end'"):
        load_asf(ASF.split(":hierarchy")[0].rsplit("end", 1)[0])
    with pytest.raises(MotionFormatError, match="not reachable"):
        load_asf(ASF.replace("    lhumerus lradius\n", ""))
    with pytest.raises(MotionFormatError, match="axis"):
        load_asf(ASF.replace("0 0 90 XYZ", "0 0 90"))


# -- files and archives ------------------------------------------------------------------------

def _tar(path: Path, files: dict[str, str], mode: str):
    with tarfile.open(path, mode) as tf:
        for name, text in files.items():
            data = text.encode()
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))


FILES = {  # the AMCs come before their ASF, as in the real CMU archive
    "mycmu/05/05_01.amc": AMC,
    "mycmu/05/05.asf": ASF,
    "mycmu/05/05_02.amc": AMC.replace("lhumerus 30", "lhumerus 45"),
    "bandai/dataset-2_walk-turn-left_not-confident_004.bvh": CHAIN,
    "bandai/README.md": "not motion",
    "other/broken.bvh": CHAIN.replace("40 50 60", "40 x 60"),
    "lonely/07_01.amc": AMC,
}


@pytest.mark.parametrize("mode,suffix", [("w:xz", ".tar.xz"), ("w:gz", ".tar.gz"),
                                         ("w", ".tar")])
def test_tar_round_trip(tmp_path, mode, suffix):
    archive = tmp_path / f"corpus{suffix}"
    _tar(archive, FILES, mode)
    names = [n for n, _ in iter_motion_files(archive)]
    assert [n.split("::")[1] for n in names] == [k for k in FILES if not k.endswith(".md")]
    errors = []
    got = {m.name: m for m in load_motions([archive], on_error=lambda p, e: errors.append((p, e)))}
    assert sorted(got) == ["05_01", "05_02", "dataset-2_walk-turn-left_not-confident_004"]
    assert [p.split("::")[1] for p, _ in errors] == ["other/broken.bvh", "lonely/07_01.amc"]
    assert all(isinstance(e, MotionFormatError) for _, e in errors)
    assert "broken.bvh:" in str(errors[0][1]) and errors[0][1].line == 20
    direct = load_amc(AMC, load_asf(ASF))
    np.testing.assert_array_equal(got["05_01"].local_rot, direct.local_rot)
    assert got["05_02"].local_rot[1, 4] == pytest.approx(ry(45), abs=1e-6)
    a = got["05_01"].meta
    assert (a["corpus"], a["subject"], a["licence"], a["source_fps"]) == (
        "cmu-asfamc", "05", "CMU", 120.0)
    assert got["05_01"].path == f"{archive}::mycmu/05/05_01.amc"
    b = got["dataset-2_walk-turn-left_not-confident_004"].meta
    assert (b["corpus"], b["subject"], b["licence"], b["source_fps"]) == (
        "bandai-2", "not-confident", "CC-BY-NC-4.0", 30.0)
    with pytest.raises(MotionFormatError):  # without on_error the first bad file raises
        list(load_motions(archive))


def test_folder_walk_puts_asf_first(tmp_path):
    for name, text in FILES.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    names = [Path(n).relative_to(tmp_path).as_posix() for n, _ in iter_motion_files(tmp_path)]
    assert names.index("mycmu/05/05.asf") < names.index("mycmu/05/05_01.amc")
    assert "bandai/README.md" not in names
    got = [m.name for m in load_motions(tmp_path, on_error=lambda p, e: None)]
    assert sorted(got) == ["05_01", "05_02", "dataset-2_walk-turn-left_not-confident_004"]


def test_guess_meta():
    assert guess_meta("x.tar.xz::cmu-bvh/13/13_10.bvh")["corpus"] == "cmu-bvh"
    assert guess_meta("cmu-bvh/13/13_10.bvh")["subject"] == "13"
    m = guess_meta("B/data/dataset-1_walk-back_giant_001.bvh")
    assert (m["corpus"], m["subject"], m["content"]) == ("bandai-1", "giant", "walk-back")
    assert guess_meta("mine/take.bvh") == {"corpus": "custom", "subject": None,
                                           "licence": None}


# -- the real CMU corpus -----------------------------------------------------------------------

def _archive(name: str) -> Path:
    path = MOCAP / name
    if not path.exists():
        pytest.skip(f"real mocap corpus not found at {path} (see shared/mocap/README.md)")
    return path


def test_cmu_first_clip_and_t_pose():
    m = next(iter(load_motions(_archive("cmu-asfamc.tar.xz"))))
    assert m.fps == 120 and m.meta["corpus"] == "cmu-asfamc" and m.num_frames > 100
    assert m.meta["unit"] == "inch/0.45" and m.meta["subject"] == m.name.split("_")[0]
    j = m.joint_names.index
    leg = np.linalg.norm(m.offsets[j("ltibia")]) + np.linalg.norm(m.offsets[j("lfoot")])
    assert 1.5 <= leg / 0.49 <= 2.0
    pos = np.zeros_like(m.offsets)  # the ASF zero pose: offsets accumulate
    for k, par in enumerate(m.parents):
        pos[k] = m.offsets[k] + (pos[par] if par >= 0 else 0)
    ends = np.array([pos[k] + o for k, o in m.end_sites.items()])
    assert 1.5 <= np.ptp(np.concatenate([pos, ends])[:, 1]) <= 2.0  # Y up
    unit = lambda v: v / np.linalg.norm(v)  # noqa: E731
    assert unit(pos[j("lwrist")] - pos[j("lhumerus")]) @ [1, 0, 0] > 0.99  # left arm +X
    assert unit(pos[j("rwrist")] - pos[j("rhumerus")]) @ [-1, 0, 0] > 0.99
    assert unit(pos[j("head")] - pos[j("lowerback")])[1] > 0.99
    assert unit(m.end_sites[j("ltoes")])[2] > 0.99  # feet point +Z: it faces +Z


@pytest.mark.slow
def test_cmu_asfamc_agrees_with_the_cmu_bvh_conversion():
    """02_01 in both archives: limb directions must match frame by frame (the BVH has one
    extra T-pose frame in front); a wrong Euler or axis convention is off by 25-65 deg."""
    amc = next(m for m in load_motions(_archive("cmu-asfamc.tar.xz")) if m.name == "02_01")
    bvh = next(load_bvh(op(), path=n) for n, op in iter_motion_files(_archive("cmu-bvh.tar.xz"))
               if n.endswith("/02_01.bvh"))
    assert bvh.num_frames == amc.num_frames + 1
    pa = np.array([fk(amc, t)[0] for t in range(0, amc.num_frames, 7)])
    pb = np.array([fk(bvh, t + 1)[0] for t in range(0, amc.num_frames, 7)])
    ja, jb = amc.joint_names.index, bvh.joint_names.index
    for a0, a1, b0, b1 in [("lhumerus", "lradius", "lShldr", "lForeArm"),
                           ("rhumerus", "rradius", "rShldr", "rForeArm"),
                           ("lfemur", "ltibia", "lThigh", "lShin"),
                           ("rtibia", "rfoot", "rShin", "rFoot"),
                           ("root", "lowerneck", "hip", "neck")]:
        da, db = pa[:, ja(a1)] - pa[:, ja(a0)], pb[:, jb(b1)] - pb[:, jb(b0)]
        cos = (da * db).sum(1) / np.linalg.norm(da, axis=1) / np.linalg.norm(db, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).mean() < 10, a1
