#!/usr/bin/env python3
"""The Unity package's release step: one place sets where the package lives, this script
makes every install line agree with it and creates the tag those lines name.

The one place: ``repository.url`` in ``unity_package/package.json`` (with ``version``). The
project has no public remote yet, so that URL is where it is to be published, not a promise
that it is reachable today; whoever publishes elsewhere changes it there and runs ``sync``.
The tag is ``unity-vX.Y.Z`` (prefixed: the repository also releases a Python package with its
own version numbers), and the install line is ``<url>?path=/unity_package#unity-vX.Y.Z``.

    python3 unity_package/Tools~/release.py check        # docs, CHANGELOG, package.json agree (CI)
    python3 unity_package/Tools~/release.py sync         # rewrite the docs' install lines and URLs
    python3 unity_package/Tools~/release.py pack [--out DIR]  # the .tgz for "Add package from tarball"
    python3 unity_package/Tools~/release.py tag [--push] # check, then tag HEAD (annotated)

``pack`` writes ``com.fipbridge.unity-X.Y.Z.tgz`` (default DIR: the repository's dist/) in
npm's layout, every entry under ``package/``, which is what Unity's "Add package from
tarball" reads: the package without Tests~ and Tools~ (development only), each .meta kept,
byte-for-byte reproducible (sorted entries, fixed times and owners). It refuses a package
that ``check`` or ``Tests~/check_package.py`` faults, and checks the tarball it wrote the same
way after unpacking it.

``tag`` refuses while unity_package/ has uncommitted changes, when the CHANGELOG has no dated
entry for the version, or when the tag already names another commit (bump the version);
tagging the same commit twice is a no-op. ``--push`` pushes the tag to the first remote, or
says that none is configured.
"""

from __future__ import annotations

import gzip
import hashlib
import importlib.util
import io
import json
import re
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

PKG = Path(__file__).resolve().parents[1]
ROOT = PKG.parent
NAME = "com.fipbridge.unity"
# An install line: a git URL (or the old placeholder) with ?path=/unity_package (or the older
# ?path=unity_package, which sync rewrites) and a revision.
INSTALL = re.compile(r"(?:https?|ssh|git|file)://[^\s`\"'<>()]+?\.git\?path=/?unity_package(?:#[\w.\-/]+)?"
                     r"|https://github\.com/<owner>/<repo>\.git\?path=/?unity_package(?:#[\w.\-/]+)?")
# Not shipped in the tarball: development only (Unity ignores ~ folders, a user needs neither).
UNSHIPPED = ("Tests~", "Tools~")


def manifest() -> dict:
    return json.loads((PKG / "package.json").read_text())


def tag_of(version: str) -> str:
    return f"unity-v{version}"


def expected(m: dict) -> dict[str, str]:
    url = m.get("repository", {}).get("url", "")
    web = url[:-4] if url.endswith(".git") else url
    tag = tag_of(m["version"])
    return {
        "install": f"{url}?path=/unity_package#{tag}",
        "documentationUrl": f"{web}/blob/{tag}/unity_package/Documentation~/index.md",
        "changelogUrl": f"{web}/blob/{tag}/unity_package/CHANGELOG.md",
        "tag": tag,
    }


def docs() -> list[Path]:
    out = [PKG / "README.md", PKG / "CHANGELOG.md", *sorted((PKG / "Documentation~").glob("*.md"))]
    out += sorted((PKG / "Samples~").rglob("*.md"))
    if (ROOT / "README.md").exists():
        out.append(ROOT / "README.md")
    return [p for p in out if p.exists()]


def changelog_entry(version: str) -> str | None:
    text = (PKG / "CHANGELOG.md").read_text()
    m = re.search(rf"^## \[{re.escape(version)}\] - \d{{4}}-\d{{2}}-\d{{2}}\n(.*?)(?=^## \[|\Z)", text, re.M | re.S)
    return m.group(1).strip() if m else None


def check() -> list[str]:
    m = manifest()
    errors = []
    url = m.get("repository", {}).get("url", "")
    if m.get("repository", {}).get("type") != "git" or not re.fullmatch(r"https://[\w.\-]+/[\w.\-]+/[\w.\-]+\.git", url):
        errors.append(f"package.json: repository must be {{type: git, url: https://HOST/OWNER/REPO.git}}, not {url!r}")
    want = expected(m)
    for key in ("documentationUrl", "changelogUrl"):
        if m.get(key) != want[key]:
            errors.append(f"package.json: {key} is {m.get(key)!r}, want {want[key]!r} (run release.py sync)")
    if changelog_entry(m["version"]) is None:
        errors.append(f"CHANGELOG.md: no dated entry '## [{m['version']}] - YYYY-MM-DD'")
    seen = 0
    for path in docs():
        text = path.read_text()
        if "<owner>" in text or "<repo>" in text:
            errors.append(f"{path.relative_to(ROOT)}: placeholder <owner>/<repo> left")
        for hit in INSTALL.findall(text):
            seen += 1
            if hit != want["install"]:
                errors.append(f"{path.relative_to(ROOT)}: install line {hit} != {want['install']} (run release.py sync)")
    if seen == 0:
        errors.append("no install line (URL?path=/unity_package#TAG) in the package's docs")
    return errors


def sync() -> None:
    m = manifest()
    want = expected(m)
    m["documentationUrl"], m["changelogUrl"] = want["documentationUrl"], want["changelogUrl"]
    (PKG / "package.json").write_text(json.dumps(m, indent=2) + "\n")
    for path in docs():
        text = path.read_text()
        new = INSTALL.sub(want["install"], text)
        if new != text:
            path.write_text(new)
            print(f"updated {path.relative_to(ROOT)}")


def package_checker():
    spec = importlib.util.spec_from_file_location("check_package", PKG / "Tests~" / "check_package.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def shipped(pkg: Path) -> list[Path]:
    """The files and folders that go into the tarball, sorted."""
    out = []
    for p in sorted(pkg.rglob("*")):
        parts = p.relative_to(pkg).parts
        if parts[0] in UNSHIPPED or any(s.startswith(".") or s == "__pycache__" for s in parts) or p.suffix == ".pyc":
            continue
        out.append(p)
    return out


def tar_bytes(pkg: Path) -> bytes:
    """package/... entries, reproducible: fixed mtime, owner and modes, no extra headers."""
    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for p in shipped(pkg):
            info = tarfile.TarInfo("package/" + p.relative_to(pkg).as_posix())
            info.mtime, info.uid, info.gid, info.uname, info.gname = 0, 0, 0, "", ""
            if p.is_dir():
                info.type, info.mode = tarfile.DIRTYPE, 0o755
                tar.addfile(info)
            else:
                data = p.read_bytes()
                info.size, info.mode = len(data), 0o644
                tar.addfile(info, io.BytesIO(data))
    out = io.BytesIO()
    with gzip.GzipFile(fileobj=out, mode="wb", mtime=0, compresslevel=9) as gz:
        gz.write(raw.getvalue())
    return out.getvalue()


def verify_tarball(path: Path, m: dict) -> list[str]:
    """What Unity needs of the tarball: gzip'd tar, every entry a file or folder under
    package/, package/package.json naming this version; unpacked, check_package passes."""
    errors = []
    with tarfile.open(path, "r:gz") as tar:
        members = tar.getmembers()
        for t in members:
            if not t.name.startswith("package/") or ".." in t.name.split("/") or not (t.isfile() or t.isdir()):
                errors.append(f"{path.name}: entry {t.name!r} is not a plain file or folder under package/")
        names = {t.name for t in members}
        if "package/package.json" not in names:
            return errors + [f"{path.name}: no package/package.json"]
        inner = json.loads(tar.extractfile("package/package.json").read())
        if (inner.get("name"), inner.get("version")) != (NAME, m["version"]):
            errors.append(f"{path.name}: package.json is {inner.get('name')} {inner.get('version')}")
        for part in UNSHIPPED:
            if any(n.startswith(f"package/{part}") for n in names):
                errors.append(f"{path.name}: ships {part}")
        with tempfile.TemporaryDirectory() as tmp:
            for t in members:   # checked above: plain entries under package/
                tar.extract(t, tmp)
            errors += [f"{path.name}: {e}" for e in package_checker().check(Path(tmp) / "package", False)]
    return errors


def pack(out_dir: Path) -> int:
    errors = check() + package_checker().check(PKG, False)
    if errors:
        print("\n".join("release: " + e for e in errors), file=sys.stderr)
        return 1
    m = manifest()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{NAME}-{m['version']}.tgz"
    data = tar_bytes(PKG)
    path.write_bytes(data)
    errors = verify_tarball(path, m)
    if errors:
        print("\n".join("release: " + e for e in errors), file=sys.stderr)
        return 1
    with tarfile.open(path, "r:gz") as tar:
        files = sum(1 for t in tar.getmembers() if t.isfile())
    print(f"release: {path} ({len(data)} bytes, {files} files, sha256 {hashlib.sha256(data).hexdigest()})")
    print("install: Window > Package Manager > + > Add package from tarball..., pick that file")
    return 0


def git(*args: str, check_rc: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=check_rc)


def tag(push: bool) -> int:
    errors = check()
    if errors:
        print("\n".join(errors), file=sys.stderr)
        return 1
    dirty = git("status", "--porcelain", "--", str(PKG)).stdout.strip()
    if dirty:
        print("release: unity_package/ has uncommitted changes; commit them first:\n" + dirty, file=sys.stderr)
        return 1
    m = manifest()
    name = tag_of(m["version"])
    head = git("rev-parse", "HEAD").stdout.strip()
    existing = git("rev-parse", "-q", "--verify", f"refs/tags/{name}^{{commit}}", check_rc=False).stdout.strip()
    if existing and existing != head:
        print(f"release: tag {name} already names {existing[:12]}, not HEAD {head[:12]}: bump the version", file=sys.stderr)
        return 1
    if existing:
        print(f"release: {name} already tags HEAD {head[:12]}")
    else:
        body = changelog_entry(m["version"]) or ""
        git("tag", "-a", name, "--cleanup=verbatim", "-m", f"{NAME} {m['version']}\n\n{body}\n")   # verbatim: keep the ### headings
        print(f"release: tagged {head[:12]} as {name}")
    print(f"install: {expected(m)['install']}")
    remotes = git("remote").stdout.split()
    if push and remotes:
        git("push", remotes[0], name)
        print(f"release: pushed {name} to {remotes[0]}")
    elif push or not remotes:
        print(f"release: no git remote configured; once {m['repository']['url']} exists: git push origin {name}")
    return 0


def main(argv: list[str]) -> int:
    cmd = argv[0] if argv else "check"
    if cmd == "check":
        errors = check()
        for e in errors:
            print("release:", e, file=sys.stderr)
        return 1 if errors else 0
    if cmd == "sync":
        sync()
        return main(["check"])
    if cmd == "pack":
        rest = argv[1:]
        out = Path(rest[rest.index("--out") + 1]) if "--out" in rest and rest.index("--out") + 1 < len(rest) else ROOT / "dist"
        return pack(out)
    if cmd == "tag":
        return tag("--push" in argv[1:])
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
