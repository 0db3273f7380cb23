// Inspector for FipConnection: connection state, frame rate, latency and the performers,
// each with Calibrate and Yaw reset buttons that send the commands to the server.
using UnityEditor;
using UnityEngine;

namespace FipBridge.Unity.Editor
{
    [CustomEditor(typeof(FipConnection))]
    public class FipConnectionEditor : UnityEditor.Editor
    {
        public override bool RequiresConstantRepaint() { return Application.isPlaying; }

        public override void OnInspectorGUI()
        {
            DrawDefaultInspector();
            var c = (FipConnection)target;
            EditorGUILayout.Space();
            if (!Application.isPlaying)
            {
                EditorGUILayout.HelpBox("Enter Play mode to connect. Start a server first, e.g. `fip-bridge demo`.", MessageType.Info);
                return;
            }
            EditorGUILayout.LabelField("State", c.State + (c.Paused ? " (app paused)" : ""));
            if (c.State == ConnectionState.Connected)
                EditorGUILayout.LabelField("Last message", (c.SecondsSinceLastMessage * 1000).ToString("F0") + " ms ago");
            if (c.Connects > 1 || c.LivenessTimeouts > 0)
                EditorGUILayout.LabelField("Reconnects", (c.Connects - 1) + "  (" + c.LivenessTimeouts + " after the server went silent)");
            if (c.State != ConnectionState.Connected && !string.IsNullOrEmpty(c.LastError))
                EditorGUILayout.HelpBox(c.LastError, MessageType.Warning);
            HelloMessage hello = c.Hello;
            if (hello != null) EditorGUILayout.LabelField("Server", hello.Server + " (" + hello.Fps.ToString("F0") + " fps model)");
            EditorGUILayout.LabelField("Latency", c.LatencyMs.ToString("F1") + " ms");
            FipSession s = c.Session;
            if (s != null && s.DecodeErrors > 0)
                EditorGUILayout.LabelField("Bad messages", s.DecodeErrors + "  (" + s.LastDecodeError + ")");

            EditorGUILayout.Space();
            EditorGUILayout.LabelField("Performers", EditorStyles.boldLabel);
            foreach (PerformerInfo p in c.Performers) PerformerRow(c, p);

            EditorGUILayout.Space();
            EditorGUILayout.BeginHorizontal();
            if (GUILayout.Button("Reconnect")) c.Connect();
            if (GUILayout.Button("Disconnect")) c.Disconnect();
            EditorGUILayout.EndHorizontal();
        }

        static void PerformerRow(FipConnection c, PerformerInfo p)
        {
            FipSession s = c.Session;
            string calibration = p.Calibrated ? "calibrated" : "not calibrated";
            CalibrationMessage cal = s == null ? null : s.Calibration(p.Id);
            if (cal != null && cal.State != "done" && cal.State != "none")
                calibration = cal.State + " " + cal.RemainingS.ToString("F1") + " s";
            EditorGUILayout.LabelField(p.Id + ": " + p.Name, c.FrameRate(p.Id).ToString("F1") + " fps, " + calibration);
            StatusMessage st = s == null ? null : s.Status(p.Id);
            if (st != null && st.Degraded) EditorGUILayout.HelpBox("Degraded: a sensor is silent.", MessageType.Warning);
            EditorGUILayout.BeginHorizontal();
            if (GUILayout.Button("Calibrate")) c.Calibrate(p.Id);
            if (GUILayout.Button("Yaw reset")) c.YawReset(p.Id);
            EditorGUILayout.EndHorizontal();
        }
    }
}
