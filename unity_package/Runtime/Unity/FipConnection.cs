// One connection to a fip-bridge server. Receives on a background thread (FipClient), so
// a slow frame never stalls the socket; the main thread reads performers and state and
// sends commands. Put one in the scene; every FipAvatar without an explicit connection uses
// the first enabled one. A dead link is noticed by the Core watchdog (no message for
// livenessTimeoutS) and re-opened; the app being paused (a Quest taken off, a phone locked)
// closes the link and resuming opens a fresh one. WebGL is refused with a message: browsers
// give C# neither threads nor sockets (use the browser viewer's JS client there).
using System;
using System.Collections.Generic;
using UnityEngine;

namespace FipBridge.Unity
{
    [AddComponentMenu("FIP Bridge/FIP Connection")]
    [DisallowMultipleComponent]
    [DefaultExecutionOrder(ExecutionOrder)]
    public class FipConnection : MonoBehaviour
    {
        /// <summary>Before FipAvatar (events are drained in Update, poses applied in LateUpdate).</summary>
        public const int ExecutionOrder = FipAvatar.ExecutionOrder - 10;
        public const string WebGLMessage = "FIP Bridge: WebGL builds are not supported: the browser gives C# no threads and no sockets. Use a desktop, Android/Quest or iOS build, or the server's browser viewer.";

        [Tooltip("The server's WebSocket URL (fip-bridge serve / fip-bridge demo).")]
        public string url = "ws://127.0.0.1:8765/ws";
        [Tooltip("The server's --token, if it has one.")]
        public string token = "";
        [Tooltip("Connect when enabled; otherwise call Connect().")]
        public bool connectOnEnable = true;
        [Tooltip("Ask for the 1 Hz status (sensor rates, calibration state) shown in the inspector.")]
        public bool requestStatus = true;
        [Tooltip("Also receive the server's 24 world joint positions with each frame (FrameMessage.Positions, via Session.FrameReceived).")]
        public bool requestPositions = false;
        [Tooltip("No message for this long (seconds): the link is presumed dead (Wi-Fi drop, frozen server) and re-opened. 0 = off.")]
        [Range(0f, 30f)] public float livenessTimeoutS = 3f;
        [Tooltip("Close the connection while the app is paused (Quest taken off, phone locked) and reconnect on resume.")]
        public bool disconnectWhilePaused = true;
        [Tooltip("How far behind the newest frame poses are shown, so network jitter never stutters. About two frames.")]
        [Range(0f, 200f)] public float interpolationDelayMs = 33f;
        [Tooltip("No frame from a performer for this long (seconds) and its avatars stop following it (they hold or blend back to the Animator, FipAvatar's When Stale). Keep it above the interpolation delay. 0 = never.")]
        [Range(0f, 5f)] public float staleTimeoutS = (float)PerformerBuffer.DefaultStaleSeconds;
        [Tooltip("Messages above this size close the connection (it reconnects).")]
        public int maxMessageBytes = Protocol.DefaultMaxServerMessageBytes;
        [Tooltip("Log calibration events and server errors to the console.")]
        public bool logEvents = true;

        static readonly List<FipConnection> Active = new List<FipConnection>();
        FipClient _client;
        // Survives "Recompile and Continue Playing" (Unity's hot reload keeps private fields;
        // the client, a plain object, comes back null), so Update can reconnect.
        bool _wantConnected;
        readonly List<FipMessage> _events = new List<FipMessage>(64);   // reused: no garbage per Update

        /// <summary>Non-frame messages (calibration, performers, ack, error, status, pong) and
        /// the local ConnectionMessage (state changes), raised on the main thread in Update.</summary>
        public event Action<FipMessage> ServerEvent;

        /// <summary>The first enabled connection (what avatars use when none is set).</summary>
        public static FipConnection Default { get { return Active.Count > 0 ? Active[0] : null; } }

        public FipClient Client { get { return _client; } }
        public FipSession Session { get { return _client == null ? null : _client.Session; } }
        public ConnectionState State { get { return _client == null ? ConnectionState.Stopped : _client.State; } }
        public string LastError { get { return _client == null ? _configError : _client.Socket.LastError; } }
        /// <summary>Why the last connect failed (token, path, refused, unreachable ...), for your own UI.</summary>
        public ConnectFailure LastFailure { get { return _client == null ? ConnectFailure.None : _client.Socket.LastFailure; } }
        string _configError = "";
        /// <summary>Seconds since the server last sent anything (0 when not connected).</summary>
        public double SecondsSinceLastMessage { get { return _client == null || State != ConnectionState.Connected ? 0 : _client.Socket.SecondsSinceLastMessage; } }
        /// <summary>Connections dropped because the server went silent.</summary>
        public long LivenessTimeouts { get { return _client == null ? 0 : _client.Socket.LivenessTimeouts; } }
        /// <summary>Connections opened (more than 1: it reconnected).</summary>
        public long Connects { get { return _client == null ? 0 : _client.Socket.Connects; } }
        public bool Paused { get { return _client != null && _client.Paused; } }
        public HelloMessage Hello { get { return _client == null ? null : _client.Session.Hello; } }
        public List<PerformerInfo> Performers { get { return _client == null ? new List<PerformerInfo>() : _client.Session.Performers; } }
        /// <summary>Server latency plus half the ping round trip, milliseconds.</summary>
        public double LatencyMs { get { return _client == null ? 0 : _client.Session.LatencyMs; } }

        /// <summary>Frames per second received for one performer (from the server's stamps).</summary>
        public double FrameRate(int performer)
        {
            return _client == null ? 0 : _client.Session.Buffer(performer).FrameRate;
        }

        void OnEnable()
        {
#if UNITY_WEBGL && !UNITY_EDITOR
            Debug.LogError(WebGLMessage, this);
            enabled = false;
            return;
#else
            if (!Active.Contains(this)) Active.Add(this);
            if (connectOnEnable) Connect();
#endif
        }

        void OnDisable()
        {
            Disconnect();
            Active.Remove(this);
        }

        /// <summary>(Re)connect with the current URL and token; reconnects by itself after that.</summary>
        /// <summary>(Re)connect with the current URL and token; reconnects by itself after that.
        /// A bad URL is logged (one line, with an example) and nothing else happens.</summary>
        public void Connect()
        {
            Disconnect();
            Uri parsed;
            string error;
            if (!FipWebSocketClient.TryParseUrl(url, out parsed, out error))
            {
                _configError = error;
                _wantConnected = false;
                Debug.LogError("FIP Bridge: " + error + ". Set the URL on " + name + "'s FipConnection.", this);
                return;
            }
            try
            {
                _client = new FipClient(url, token, maxMessageBytes);
            }
            catch (ArgumentException e)
            {
                _configError = e.Message;
                _wantConnected = false;
                Debug.LogError("FIP Bridge: " + e.Message, this);
                return;
            }
            _configError = "";
            _client.Socket.LivenessTimeoutSeconds = livenessTimeoutS;
            _client.Session.DelaySeconds = interpolationDelayMs / 1000.0;
            _client.Session.StaleSeconds = staleTimeoutS;
            _client.Subscribe(null, Protocol.Unity, requestStatus, requestPositions);
            _client.Start();
            _wantConnected = true;
        }

        public void Disconnect()
        {
            _wantConnected = false;
            if (_client == null) return;
            _client.Stop();
            _client = null;
        }

        void Update()
        {
            if (_client == null)
            {
                if (_wantConnected) Connect();   // after a domain reload in Play mode
                return;
            }
            _client.Session.DelaySeconds = interpolationDelayMs / 1000.0;
            _client.Session.StaleSeconds = staleTimeoutS;
            _client.Socket.LivenessTimeoutSeconds = livenessTimeoutS;
            _client.Session.DrainEvents(_events);
            for (int i = 0; i < _events.Count; i++)
            {
                FipMessage e = _events[i];
                if (logEvents) Log(e);
                var handler = ServerEvent;
                if (handler != null) handler(e);
            }
            _events.Clear();
        }

        void OnApplicationPause(bool paused)
        {
            if (!disconnectWhilePaused || _client == null) return;
            if (paused) _client.Pause();
            else _client.Resume();
        }

        void Log(FipMessage e)
        {
            var conn = e as ConnectionMessage;
            if (conn != null)
            {
                if (conn.State == ConnectionState.Connected) Debug.Log("FIP Bridge: connected to " + url + (conn.Connects > 1 ? " (reconnect " + (conn.Connects - 1) + ")" : ""), this);
                else if (conn.State == ConnectionState.WaitingToReconnect && conn.Reason.Length > 0) Debug.LogWarning("FIP Bridge: " + conn.Reason, this);
                return;
            }
            var cal = e as CalibrationMessage;
            if (cal != null)
            {
                Debug.Log(string.Format("FIP Bridge: performer {0} calibration {1} {2}", cal.Performer, cal.State, cal.Message), this);
                return;
            }
            var err = e as ErrorMessage;
            if (err != null) Debug.LogWarning("FIP Bridge: server error " + err.Code + ": " + err.Message, this);
        }

        /// <summary>Start the server-side calibration (stand in the pose when the countdown ends).
        /// Returns the command id, -1 when not connected.</summary>
        public long Calibrate(int performer, string pose = "tpose", float countdownS = 3f, float holdS = 3f)
        {
            return _client == null ? -1 : _client.Calibrate(performer, pose, countdownS, holdS);
        }

        /// <summary>Make the performer's current facing the avatar's forward.</summary>
        public long YawReset(int performer) { return _client == null ? -1 : _client.YawReset(performer); }

        public long SetMeasurements(int performer, int sex, float height, float arm, float leg)
        {
            if (_client == null) return -1;
            return _client.SetMeasurements(performer, new Measurements { Sex = sex, Height = height, Arm = arm, Leg = leg });
        }

        void OnApplicationQuit() { Disconnect(); }
    }
}
