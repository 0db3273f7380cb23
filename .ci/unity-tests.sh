#!/usr/bin/env bash
# C# tests of the Unity package (unity_package/, issues 5, 14 and 26), without Unity: compile
# Runtime/Core alone, then Runtime/Unity, Editor and the samples against the hand-written
# UnityEngine / UnityEditor stubs in unity_package/Tests~/Stubs, all with -warnaserror, three
# times: as for Unity 2021.3, with UNITY_2023_1_OR_NEWER (Unity 6: FindObjectOfType is an
# obsolete error there) and with UNITY_WEBGL (the WebGL guard); the Network Pose sample's
# Netcode half against a Netcode stub, and the Unity Test Framework assembly (Tests/Runtime).
# Run the NUnit tests (Core, and the Unity layer against the stubs), including the live ones
# against two real `fip-bridge demo` servers on 127.0.0.1 (started and stopped here by pid):
# one next to a Python client recording the same frames, one that the liveness test freezes
# with SIGSTOP; the stale-frames and connect-error tests start their own (FIP_LIVE_DEMO):
# frozen, killed and restarted, and one with --token. Measures the whole process's garbage per
# frame under mono's log profiler (Tests~/Alloc, <= 64 B). Checks the release files
# (unity_package/Tools~/release.py check) and packs the tarball. Prints the measured
# allocation, liveness, connect-error and pose-codec lines, then "C# tests: N passed, N
# failed"; fails if any failed or none ran.
set -euo pipefail
cd "$(dirname "$0")/.."
PKG=unity_package

need=()
for p in mono-mcs nunit-console libnunit-cil-dev socat libmono-profiler mono-utils; do
    dpkg -s "$p" >/dev/null 2>&1 || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    export DEBIAN_FRONTEND=noninteractive
    $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null 2>&1 \
        || { $SUDO apt-get update -qq >/dev/null && $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null; }
fi

OUT=$(mktemp -d "${TMPDIR:-/tmp}/fip-unity.XXXXXX")
SERVER_PID=""; REC_PID=""; STOP_PID=""; ALLOC_PID=""
cleanup() {
    [ -n "$STOP_PID" ] && kill -CONT "$STOP_PID" 2>/dev/null || true   # in case a test left it frozen
    for pid in $ALLOC_PID $REC_PID $SERVER_PID $STOP_PID; do
        kill "$pid" 2>/dev/null || true
        wait "$pid" 2>/dev/null || true
    done
    if [ -n "${FIP_KEEP_BUILD:-}" ]; then echo "build kept in $OUT" >&2; else rm -rf "$OUT"; fi
}
trap cleanup EXIT

# The package's own checks: package.json, asmdefs, a .meta with its stable GUID everywhere.
python3 "$PKG/Tests~/check_package.py" "$PKG"
# The release: package.json's repository URL and version agree with every install line in the
# docs and the CHANGELOG (release.py sets them; its tag step is tested in a scratch clone).
python3 "$PKG/Tools~/release.py" check
python3 "$PKG/Tools~/test_release.py"
# The tarball a user installs with "Add package from tarball" (checked by pack itself).
python3 "$PKG/Tools~/release.py" pack --out "$OUT/dist"

MCS=(mcs -langversion:7.2 -warnaserror -debug- -target:library)
NUNIT=/usr/lib/cli/nunit.framework-2.6.3/nunit.framework.dll
src() { find "$@" -name '*.cs' | LC_ALL=C sort; }
"${MCS[@]}" -out:"$OUT/FipBridge.Core.dll" $(src "$PKG/Runtime/Core")
# The Unity side for each API level; the last (plain 2021.3) build is the one tested.
for defines in -define:UNITY_2023_1_OR_NEWER -define:UNITY_WEBGL -define:FIP_PLAIN; do
    "${MCS[@]}" $defines -out:"$OUT/UnityEngine.dll" "$PKG/Tests~/Stubs/UnityEngine.cs"
    "${MCS[@]}" $defines -out:"$OUT/UnityEditor.dll" -r:"$OUT/UnityEngine.dll" "$PKG/Tests~/Stubs/UnityEditor.cs"
    "${MCS[@]}" $defines -out:"$OUT/FipBridge.Unity.dll" -r:"$OUT/UnityEngine.dll" -r:"$OUT/FipBridge.Core.dll" $(src "$PKG/Runtime/Unity")
    "${MCS[@]}" $defines -out:"$OUT/FipBridge.Editor.dll" -r:"$OUT/UnityEngine.dll" -r:"$OUT/UnityEditor.dll" \
        -r:"$OUT/FipBridge.Core.dll" -r:"$OUT/FipBridge.Unity.dll" $(src "$PKG/Editor")
    "${MCS[@]}" $defines -out:"$OUT/FipBridge.Samples.dll" -r:"$OUT/UnityEngine.dll" -r:"$OUT/FipBridge.Core.dll" \
        -r:"$OUT/FipBridge.Unity.dll" $(src "$PKG/Samples~")
done
# The Network Pose sample's Netcode half, against a Netcode stub (Unity compiles it only with
# com.unity.netcode.gameobjects installed, as FIP_NETCODE).
"${MCS[@]}" -out:"$OUT/Unity.Netcode.Runtime.dll" -r:"$OUT/UnityEngine.dll" "$PKG/Tests~/Stubs/UnityNetcode.cs"
"${MCS[@]}" -define:FIP_NETCODE -out:"$OUT/FipBridge.Samples.Netcode.dll" -r:"$OUT/UnityEngine.dll" -r:"$OUT/FipBridge.Core.dll" \
    -r:"$OUT/FipBridge.Unity.dll" -r:"$OUT/Unity.Netcode.Runtime.dll" $(src "$PKG/Samples~/NetworkPose")
"${MCS[@]}" -out:"$OUT/FipBridge.Tests.dll" -r:"$OUT/FipBridge.Core.dll" -r:"$NUNIT" \
    $(src "$PKG/Tests~/Core" "$PKG/Tests~/Live")
# The Unity Test Framework tests (Tests/Runtime, for a project that opens the package in Unity):
# compiled against the stubs; Unity's Test Runner runs them, not this script.
"${MCS[@]}" -define:UNITY_INCLUDE_TESTS -out:"$OUT/FipBridge.Tests.Runtime.dll" -r:"$OUT/UnityEngine.dll" -r:"$OUT/FipBridge.Core.dll" \
    -r:"$OUT/FipBridge.Unity.dll" -r:"$NUNIT" $(src "$PKG/Tests/Runtime")
"${MCS[@]}" -target:exe -out:"$OUT/WholeProcess.exe" -r:"$OUT/FipBridge.Core.dll" $(src "$PKG/Tests~/Alloc")
"${MCS[@]}" -out:"$OUT/FipBridge.UnityTests.dll" -r:"$OUT/FipBridge.Core.dll" -r:"$OUT/FipBridge.Unity.dll" \
    -r:"$OUT/FipBridge.Samples.dll" -r:"$OUT/UnityEngine.dll" -r:"$NUNIT" $(src "$PKG/Tests~/Unity")

# The live server: the shipped model if installed, else the real architecture with random
# weights (the wire does not care what the network learned).
export FIP_VECTORS="$PWD/protocol/vectors"
unset FIP_LIVE_URL FIP_LIVE_RECORD FIP_LIVE_STOP_URL FIP_LIVE_STOP_PID FIP_LIVE_DEMO
LIVE_ERROR=""
if command -v fip-bridge >/dev/null 2>&1 && fip-bridge demo --help 2>/dev/null | grep -q -- '--port'; then
    CKPT=()
    if ! python3 -c "import sys; from fip_bridge.model import stream; sys.exit(0 if stream.DEFAULT_CHECKPOINT.is_file() else 1)" 2>/dev/null; then
        python3 -c "import sys, torch; torch.manual_seed(0); from fip_bridge.model import FIP, save_checkpoint; \
save_checkpoint(sys.argv[1], FIP().eval(), {'note': 'random weights, for the C# live test'})" "$OUT/random.pt"
        CKPT=(--checkpoint "$OUT/random.pt")
    fi
    free_port() { python3 -c "import socket; s = socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])"; }
    wait_port() {   # port pid: until it accepts, or the server died
        for _ in $(seq 1 300); do
            python3 -c "import socket, sys; socket.create_connection(('127.0.0.1', int(sys.argv[1])), 0.5)" "$1" 2>/dev/null && return 0
            kill -0 "$2" 2>/dev/null || return 1
            sleep 0.3
        done
        return 1
    }
    # The stale-frames test starts (and kills, and restarts) servers of its own with this, plus --port.
    export FIP_LIVE_DEMO="fip-bridge demo --host 127.0.0.1 --seconds 300 --vmc off --threads 1 ${CKPT[*]}"
    PORT=$(free_port)
    fip-bridge demo --host 127.0.0.1 --port "$PORT" --seconds 300 --vmc off --threads 1 "${CKPT[@]}" \
        >"$OUT/server.log" 2>&1 &
    SERVER_PID=$!
    STOP_PORT=$(free_port)
    fip-bridge demo --host 127.0.0.1 --port "$STOP_PORT" --seconds 300 --vmc off --threads 1 "${CKPT[@]}" \
        >"$OUT/server-stop.log" 2>&1 &
    STOP_PID=$!
    if wait_port "$PORT" "$SERVER_PID"; then
        python3 "$PKG/Tests~/Live/record_frames.py" "ws://127.0.0.1:$PORT/ws" "$OUT/python-frames.jsonl" 240 \
            >"$OUT/recorder.log" 2>&1 &
        REC_PID=$!
        export FIP_LIVE_URL="ws://127.0.0.1:$PORT/ws" FIP_LIVE_RECORD="$OUT/python-frames.jsonl"
        # Garbage per frame of the whole process (every thread), by mono's log profiler: 30 s
        # after 5 s of warm-up, alongside the tests (allocation counts do not mind the load).
        (cd "$OUT" && exec mono --profile=log:alloc,output="$OUT/alloc.mlpd" WholeProcess.exe "$FIP_LIVE_URL" 30 5) \
            >"$OUT/alloc.log" 2>&1 &
        ALLOC_PID=$!
    else
        LIVE_ERROR="fip-bridge demo did not start: $(tail -3 "$OUT/server.log" | tr '\n' ' ')"
    fi
    if wait_port "$STOP_PORT" "$STOP_PID"; then
        export FIP_LIVE_STOP_URL="ws://127.0.0.1:$STOP_PORT/ws" FIP_LIVE_STOP_PID="$STOP_PID"
    else
        LIVE_ERROR="${LIVE_ERROR}second fip-bridge demo did not start: $(tail -3 "$OUT/server-stop.log" | tr '\n' ' ')"
    fi
else
    echo "C# live test: skipped (no 'fip-bridge demo --port' on this machine)" >&2
fi

(cd "$OUT" && nunit-console -nologo -noshadow FipBridge.Tests.dll FipBridge.UnityTests.dll -xml=TestResult.xml >nunit.log 2>&1) || true
[ -f "$OUT/TestResult.xml" ] || { tail -40 "$OUT/nunit.log" >&2; echo "C# tests: 0 passed, 1 failed"; exit 1; }
if [ -n "$ALLOC_PID" ]; then
    if wait "$ALLOC_PID" && read -r W T N < <(awk '/^window/ {print $2, $3, $5}' "$OUT/alloc.log") && [ "${N:-0}" -gt 0 ]; then
        BYTES=$(mprof-report --time="$W-$T" --reports=alloc "$OUT/alloc.mlpd" 2>/dev/null | awk '$1 ~ /^[0-9]+$/ {s += $1} END {print s + 0}')
        PER=$(python3 -c "import sys; print(f'{int(sys.argv[1]) / int(sys.argv[2]):.1f}')" "$BYTES" "$N")
        echo "alloc: whole process, every thread (mono --profile=log:alloc), FipClient on the live server for 30 s: $PER B per frame ($BYTES B over $N frames)"
        python3 -c "import sys; sys.exit(0 if float(sys.argv[1]) <= 64 else 1)" "$PER" \
            || LIVE_ERROR="${LIVE_ERROR}whole-process allocation $PER B per frame is over 64. "
    else
        LIVE_ERROR="${LIVE_ERROR}the whole-process allocation run failed: $(tail -3 "$OUT/alloc.log" | tr '\n' ' ')"
    fi
    ALLOC_PID=""
fi
# The measurements the tests print (bytes per frame, liveness timings, missing-bone errors,
# the connect error messages, the pose codec's sizes and errors).
grep -hE '^\.*(alloc|liveness|missing bones|missing Chest|connect error|pose codec)[^:]*:' "$OUT/nunit.log" | sed -E 's/^\.+//' || true

python3 - "$OUT/TestResult.xml" "$LIVE_ERROR" <<'EOF'
import sys, xml.etree.ElementTree as ET
root = ET.parse(sys.argv[1]).getroot()
n = {k: int(root.get(k, 0)) for k in ("total", "errors", "failures", "invalid", "inconclusive", "ignored")}
failed = n["errors"] + n["failures"] + n["invalid"] + (1 if sys.argv[2] else 0)
passed = n["total"] - n["errors"] - n["failures"] - n["inconclusive"]
for case in root.iter("test-case"):
    if case.get("success") == "False" or case.get("result") in ("Error", "Failure", "NotRunnable"):
        msg = case.find("./failure/message") if case.find("./failure/message") is not None else case.find("./reason/message")
        text = (msg.text or "").strip().splitlines() if msg is not None else []
        print(f"FAILED {case.get('name')}: {text[0] if text else case.get('result')}", file=sys.stderr)
    elif case.get("result") == "Ignored":
        msg = case.find("./reason/message")
        print(f"ignored {case.get('name')}: {(msg.text or '').strip() if msg is not None else ''}", file=sys.stderr)
if sys.argv[2]:
    print("FAILED live server: " + sys.argv[2], file=sys.stderr)
print(f"C# tests: {passed} passed, {failed} failed")
sys.exit(1 if failed or passed == 0 else 0)
EOF
