#!/usr/bin/env python3
"""Tests of release.py in a scratch git repository holding a copy of unity_package/ (the
working tree's), so the real repository's tags are never touched: tag creates the tag the
docs name, at HEAD, annotated with the CHANGELOG entry; again is a no-op; it refuses
uncommitted changes, an undated version and a tag on another commit; sync makes a changed
repository URL agree everywhere; pack writes the tarball Unity's "Add package from tarball"
reads (every entry under package/, metas kept, Tests~ and Tools~ left out, the same bytes
twice) and refuses a package with a missing .meta. Run by .ci/unity-tests.sh; exits non-zero
on a failure."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

PKG = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.org",
       "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@example.org"}


def run(cwd: Path, *cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=ENV)


def main() -> int:
    failures = []

    def expect(cond: bool, what: str, proc: subprocess.CompletedProcess | None = None) -> None:
        if not cond:
            failures.append(what + ("" if proc is None else f"\n  stdout: {proc.stdout}\n  stderr: {proc.stderr}"))

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        shutil.copytree(PKG, root / "unity_package", ignore=shutil.ignore_patterns("__pycache__"))
        rel = root / "unity_package" / "Tools~" / "release.py"
        run(root, "git", "init", "-q")
        run(root, "git", "add", ".")
        run(root, "git", "commit", "-q", "-m", "package")
        version = json.loads((root / "unity_package/package.json").read_text())["version"]
        tag = f"unity-v{version}"

        p = run(root, sys.executable, str(rel), "check")
        expect(p.returncode == 0, "check fails on the package as committed", p)
        p = run(root, sys.executable, str(rel), "tag")
        expect(p.returncode == 0 and f"tagged" in p.stdout, "tag did not tag", p)
        head = run(root, "git", "rev-parse", "HEAD").stdout.strip()
        tagged = run(root, "git", "rev-parse", f"{tag}^{{commit}}").stdout.strip()
        expect(tagged == head, f"{tag} is not at HEAD")
        kind = run(root, "git", "cat-file", "-t", tag).stdout.strip()
        expect(kind == "tag", "the tag is not annotated")
        msg = run(root, "git", "tag", "-l", "--format=%(contents)", tag).stdout
        expect(f"com.fipbridge.unity {version}" in msg and "###" in msg, "the tag message lacks the CHANGELOG entry")
        readme = (root / "unity_package/README.md").read_text()
        expect(f"?path=/unity_package#{tag}" in readme, "the README does not name the tag created")
        p = run(root, sys.executable, str(rel), "tag")
        expect(p.returncode == 0 and "already tags HEAD" in p.stdout, "tagging again is not a no-op", p)

        (root / "unity_package/README.md").write_text(readme + "\nedited\n")
        p = run(root, sys.executable, str(rel), "tag")
        expect(p.returncode == 1 and "uncommitted" in p.stderr, "tag accepted uncommitted changes", p)
        run(root, "git", "commit", "-q", "-am", "edit")
        p = run(root, sys.executable, str(rel), "tag")
        expect(p.returncode == 1 and "bump the version" in p.stderr, "tag moved an existing tag", p)

        # pack: the tarball for "Add package from tarball".
        p = run(root, sys.executable, str(rel), "pack")
        tgz = root / "dist" / f"com.fipbridge.unity-{version}.tgz"
        expect(p.returncode == 0 and tgz.is_file(), "pack wrote no tarball", p)
        if tgz.is_file():
            first = tgz.read_bytes()
            with tarfile.open(tgz, "r:gz") as tar:
                members = tar.getmembers()
                inner = json.loads(tar.extractfile("package/package.json").read())
            names = {t.name for t in members}
            expect(all(n.startswith("package/") for n in names), "an entry outside package/")
            expect(inner["version"] == version, "the tarball's package.json is another version")
            expect(not any(n.startswith(("package/Tests~", "package/Tools~")) for n in names), "Tests~ or Tools~ shipped")

            def needs_meta(name: str) -> bool:   # as Unity imports: no ~ folder, or inside a sample
                parts = name.split("/")[1:]
                tilde = [i for i, x in enumerate(parts) if x.endswith("~")]
                return not name.endswith(".meta") and (not tilde or (parts[0] == "Samples~" and tilde == [0] and len(parts) > 1))
            unmeta = [n for n in sorted(names) if needs_meta(n) and n + ".meta" not in names]
            expect(not unmeta, f"shipped without a .meta: {unmeta[:3]}")
            expect("package/Runtime/Core/PoseCodec.cs" in names and "package/Samples~/NetworkPose/FipNetcodePose.cs" in names, "code missing")
            p = run(root, sys.executable, str(rel), "pack")
            expect(p.returncode == 0 and tgz.read_bytes() == first, "a second pack gave other bytes (not reproducible)", p)
        meta = root / "unity_package/Runtime/Core/PoseCodec.cs.meta"
        saved = meta.read_text()
        meta.unlink()
        p = run(root, sys.executable, str(rel), "pack", "--out", str(root / "other"))
        expect(p.returncode == 1 and "no .meta" in p.stderr and not (root / "other").exists(), "pack accepted a missing .meta", p)
        meta.write_text(saved)

        m = json.loads((root / "unity_package/package.json").read_text())
        m["version"] = "9.9.9"
        (root / "unity_package/package.json").write_text(json.dumps(m, indent=2) + "\n")
        p = run(root, sys.executable, str(rel), "check")
        expect(p.returncode == 1 and "no dated entry '## [9.9.9]" in p.stderr, "check passed without a CHANGELOG entry", p)

        m["version"] = version
        m["repository"]["url"] = "https://git.example.org/someone/fip-fork.git"
        (root / "unity_package/package.json").write_text(json.dumps(m, indent=2) + "\n")
        p = run(root, sys.executable, str(rel), "check")
        expect(p.returncode == 1 and "run release.py sync" in p.stderr, "check passed with a stale URL", p)
        p = run(root, sys.executable, str(rel), "sync")
        expect(p.returncode == 0, "sync did not make the docs agree", p)
        readme = (root / "unity_package/README.md").read_text()
        expect(f"https://git.example.org/someone/fip-fork.git?path=/unity_package#{tag}" in readme, "sync left the README's install line")
        m = json.loads((root / "unity_package/package.json").read_text())
        expect(m["documentationUrl"].startswith("https://git.example.org/someone/fip-fork/blob/" + tag), "sync left documentationUrl")

    for f in failures:
        print("release test FAILED:", f, file=sys.stderr)
    print(f"release tests: {len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
