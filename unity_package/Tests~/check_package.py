"""Checks (and with --write, makes) what Unity needs to import this package from a git URL:
package.json, one asmdef per code folder, and a .meta with a stable GUID for every file and
folder. GUIDs are md5("com.fipbridge.unity/" + path): deterministic, so regenerating never
changes them and references to the package's assets survive updates. Folders ending in "~"
are ignored by Unity; only the samples inside Samples~ carry metas (Unity copies them into
the project with their GUIDs).

usage: python3 check_package.py PACKAGE_DIR [--write]
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
from pathlib import Path

NAME = "com.fipbridge.unity"
IMPORTERS = {".cs": "MonoImporter", ".asmdef": "AssemblyDefinitionImporter",
             ".md": "TextScriptImporter", ".txt": "TextScriptImporter", ".json": "TextScriptImporter"}
# Assemblies of other packages a sample may reference, with the package whose presence its
# asmdef must test in versionDefines (the code using them sits under that define).
OPTIONAL_REFERENCES = {"Unity.Netcode.Runtime": "com.unity.netcode.gameobjects"}
# The Unity Test Framework's assemblies: allowed in a test assembly (UNITY_INCLUDE_TESTS, compiled
# only for a project that lists the package in "testables").
TEST_REFERENCES = {"UnityEngine.TestRunner", "UnityEditor.TestRunner"}
MONO_EXTRA = ("  serializedVersion: 2\n  defaultReferences: []\n  executionOrder: 0\n"
              "  icon: {instanceID: 0}\n")


def guid(rel: str) -> str:
    return hashlib.md5(f"{NAME}/{rel}".encode()).hexdigest()


def meta_text(rel: str, is_dir: bool) -> str:
    if is_dir:
        importer, head, extra = "DefaultImporter", "folderAsset: yes\n", ""
    elif rel == "package.json":
        importer, head, extra = "PackageManifestImporter", "", ""
    else:
        importer = IMPORTERS.get(Path(rel).suffix, "DefaultImporter")
        head, extra = "", MONO_EXTRA if importer == "MonoImporter" else ""
    return (f"fileFormatVersion: 2\nguid: {guid(rel)}\n{head}{importer}:\n  externalObjects: {{}}\n"
            f"{extra}  userData: \n  assetBundleName: \n  assetBundleVariant: \n")


def assets(pkg: Path) -> dict[str, bool]:
    """Every path Unity imports (relative, posix) -> is it a folder."""
    out = {}
    for p in sorted(pkg.rglob("*")):
        rel = p.relative_to(pkg).as_posix()
        parts = rel.split("/")
        if p.name.endswith(".meta") or any(s.startswith(".") for s in parts):
            continue
        tilde = [i for i, s in enumerate(parts) if s.endswith("~")]
        if tilde and not (parts[0] == "Samples~" and tilde == [0] and len(parts) > 1):
            continue   # Unity skips ~ folders; sample contents keep metas for when they are copied
        out[rel] = p.is_dir()
    return out


def check(pkg: Path, write: bool) -> list[str]:
    errors = []
    found = assets(pkg)
    for rel, is_dir in found.items():
        meta = pkg / (rel + ".meta")
        want = meta_text(rel, is_dir)
        if write and (not meta.exists() or meta.read_text() != want):
            meta.write_text(want)
        if not meta.exists():
            errors.append(f"{rel}: no .meta")
        elif f"guid: {guid(rel)}\n" not in meta.read_text():
            errors.append(f"{rel}.meta: GUID is not md5 of its path (run with --write)")
    for meta in pkg.rglob("*.meta"):
        rel = meta.relative_to(pkg).as_posix()[:-5]
        if rel not in found:
            if write:
                meta.unlink()
            else:
                errors.append(f"{rel}.meta: orphan (its asset is gone or Unity ignores it)")

    manifest = json.loads((pkg / "package.json").read_text())
    for key in ("name", "version", "displayName", "description", "unity"):
        if not manifest.get(key):
            errors.append(f"package.json: no {key}")
    if manifest.get("name") != NAME or manifest.get("unity") != "2021.3":
        errors.append("package.json: name must be com.fipbridge.unity, unity 2021.3")
    if not re.fullmatch(r"\d+\.\d+\.\d+(-[\w.]+)?", manifest.get("version", "")):
        errors.append("package.json: version is not semver")
    for s in manifest.get("samples", []):
        if not (pkg / s["path"]).is_dir():
            errors.append(f"package.json: sample path {s['path']} missing")
    changelog = (pkg / "CHANGELOG.md").read_text() if (pkg / "CHANGELOG.md").exists() else ""
    if f"[{manifest.get('version')}]" not in changelog:
        errors.append("CHANGELOG.md: no entry for the package version")

    asmdefs = {}
    for a in pkg.rglob("*.asmdef"):
        if "Tests~" in a.parts:
            continue
        d = json.loads(a.read_text())
        asmdefs[d["name"]] = (a, d)
    for folder in {p.parent for p in pkg.rglob("*.cs") if "Tests~" not in p.parts}:
        if not list(folder.glob("*.asmdef")):
            errors.append(f"{folder.relative_to(pkg)}: code folder without an asmdef")
    for name, (path, d) in asmdefs.items():
        guarded = {v.get("name") for v in d.get("versionDefines", [])}
        for ref in d.get("references", []):
            if ref in asmdefs:
                continue
            if OPTIONAL_REFERENCES.get(ref) in guarded:
                continue   # another package's assembly, used only under its version define
            if ref in TEST_REFERENCES and "UNITY_INCLUDE_TESTS" in d.get("defineConstraints", []):
                continue
            errors.append(f"{path.name}: reference {ref} is not in the package"
                          + (f" (allowed with a versionDefines entry for {OPTIONAL_REFERENCES[ref]})" if ref in OPTIONAL_REFERENCES else ""))
        rel = path.relative_to(pkg).as_posix()
        if rel.startswith("Editor/") and d.get("includePlatforms") != ["Editor"]:
            errors.append(f"{path.name}: the Editor assembly must include only the Editor platform")
        if rel.startswith("Runtime/Core/") and not d.get("noEngineReferences"):
            errors.append(f"{path.name}: Core must set noEngineReferences")
    return errors


if __name__ == "__main__":
    pkg = Path(sys.argv[1])
    errs = check(pkg, "--write" in sys.argv[2:])
    for e in errs:
        print("unity_package:", e, file=sys.stderr)
    sys.exit(1 if errs else 0)
