// Quick Start sample: drop any Humanoid models into the scene, list them in `avatars`, press
// Play. Each gets a FipAvatar of a FipConnection (created if the scene has none), bound to
// the performers the server reports, in ascending id order (ids need not be 0, 1, 2: a
// server with performers 3 and 7 drives avatars[0] with 3 and avatars[1] with 7), rebound
// when the server's list changes. A small on-screen panel shows the connection with
// Calibrate and Yaw reset buttons, so it also works in a player build.
using UnityEngine;

namespace FipBridge.Unity.Samples
{
    [AddComponentMenu("FIP Bridge/Samples/FIP Quick Start")]
    public class FipQuickStart : MonoBehaviour
    {
        [Tooltip("Humanoid models to drive; the first follows the server's lowest performer id, the next the second lowest, ...")]
        public Animator[] avatars = new Animator[0];
        [Tooltip("Used only when the scene has no FipConnection yet.")]
        public string url = "ws://127.0.0.1:8765/ws";
        public bool showPanel = true;

        FipConnection _connection;
        FipAvatar[] _driven = new FipAvatar[0];

        void Awake()
        {
            _connection = FipUnityCompat.FindFirst<FipConnection>();
            if (_connection == null)
            {
                var go = new GameObject("FIP Connection");
                go.SetActive(false);   // set the URL before OnEnable connects
                _connection = go.AddComponent<FipConnection>();
                _connection.url = url;
                go.SetActive(true);
            }
            _driven = new FipAvatar[avatars.Length];
            for (int i = 0; i < avatars.Length; i++)
            {
                if (avatars[i] == null) continue;
                FipAvatar a = avatars[i].GetComponent<FipAvatar>();
                if (a == null) a = avatars[i].gameObject.AddComponent<FipAvatar>();
                a.connection = _connection;
                _driven[i] = a;
            }
        }

        void Update()
        {
            // Bind by the ids the server announced (hello / performers), not by position.
            FipSession s = _connection == null ? null : _connection.Session;
            if (s == null) return;
            for (int i = 0; i < _driven.Length; i++)
            {
                int id = s.PerformerIdAt(i);
                if (_driven[i] != null && id >= 0 && _driven[i].performerId != id) _driven[i].performerId = id;
            }
        }

        void OnGUI()
        {
            if (!showPanel || _connection == null) return;
            GUILayout.BeginArea(new Rect(10, 10, 330, 400), GUI.skin.box);
            GUILayout.Label("FIP Bridge: " + _connection.State + "  " + _connection.url);
            GUILayout.Label("latency " + _connection.LatencyMs.ToString("F1") + " ms");
            FipSession s = _connection.Session;
            for (int i = 0; s != null && i < s.PerformerCount; i++)
            {
                PerformerInfo p = s.Performer(s.PerformerIdAt(i));
                if (p == null) continue;
                GUILayout.Label(p.Id + " " + p.Name + ": " + _connection.FrameRate(p.Id).ToString("F0") + " fps" + (p.Calibrated ? "" : ", not calibrated"));
                GUILayout.BeginHorizontal();
                if (GUILayout.Button("Calibrate")) _connection.Calibrate(p.Id);
                if (GUILayout.Button("Yaw reset")) _connection.YawReset(p.Id);
                GUILayout.EndHorizontal();
            }
            GUILayout.EndArea();
        }
    }
}
