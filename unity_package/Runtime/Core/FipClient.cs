// Transport + session: what FipConnection (Unity) and the live test both use, so the code
// path tested against the real server is the one a game runs. Commands are encoded here.
// The transport's heartbeat sends a ping each second from the background thread (its pong
// keeps an otherwise idle link alive for the watchdog and measures the round trip), and
// every connection state change is queued as a ConnectionMessage event. Leaving Connected
// clears the session's buffers.
using System;
using System.Diagnostics;

namespace FipBridge
{
    public class FipClient : IDisposable
    {
        static readonly Stopwatch Clock = Stopwatch.StartNew();

        public readonly FipSession Session = new FipSession();
        public readonly FipWebSocketClient Socket;
        SubscribeCommand _subscription = new SubscribeCommand();
        double _lastPingS = double.NegativeInfinity;
        readonly object _pingLock = new object();
        bool _paused;

        /// <summary>Seconds on a monotonic local clock; the buffers' "now".</summary>
        public static double Now { get { return Clock.Elapsed.TotalSeconds; } }

        public FipClient(string url, string token = null, int maxMessageBytes = Protocol.DefaultMaxServerMessageBytes)
        {
            Socket = new FipWebSocketClient(url, token, maxMessageBytes);
            Session.MaxMessageBytes = maxMessageBytes;
            Socket.Connected += OnConnected;
            Socket.MessageReceived += (data, count) => Session.Receive(data, count, Now);
            Socket.Heartbeat += () => PingIfDue(Socket.HeartbeatSeconds * 0.9);
            Socket.StateChanged += (state, reason) =>
            {
                // Cleared at the drop, not at the next connect: a server that never returns
                // must not leave a pose to sample.
                if (state != ConnectionState.Connected) Session.OnDisconnected();
                string why = state == ConnectionState.Stopped && _paused ? "paused" : reason;
                Session.Enqueue(new ConnectionMessage { State = state, Reason = why ?? "", Connects = Socket.Connects });
            };
        }

        public ConnectionState State { get { return Socket.State; } }
        /// <summary>True between Pause() and Resume().</summary>
        public bool Paused { get { return _paused; } }

        public void Start() { _paused = false; Socket.Start(); }
        public void Stop() { Socket.Stop(); }
        public void Dispose() { Socket.Dispose(); }

        /// <summary>The app is suspended (OnApplicationPause(true): a Quest taken off, a phone
        /// locked): close the socket now rather than leave it to die; Resume() opens a fresh one.</summary>
        public void Pause()
        {
            if (_paused) return;
            _paused = true;
            Socket.Stop(500);
        }

        /// <summary>Back from a pause: reconnect at once (the old link is gone or stale).</summary>
        public void Resume()
        {
            if (!_paused) return;
            _paused = false;
            Socket.Start();
        }

        void OnConnected()
        {
            Session.OnConnected();
            SubscribeCommand s;
            lock (this) s = _subscription;
            // The default subscription is what a new connection already has; only send others.
            if (s.Performers != null || s.Convention != Protocol.Unity || s.Status || s.Positions) SendSubscribe(s);
        }

        void SendSubscribe(SubscribeCommand s)
        {
            var copy = new SubscribeCommand { Performers = s.Performers, Convention = s.Convention, Status = s.Status, Positions = s.Positions };
            Socket.Send(ProtocolEncoder.Encode(Session.Subscribe(copy)));
        }

        /// <summary>Choose performers (null: all), the convention, status messages and the
        /// server's world joint positions per frame (FrameMessage.Positions); kept across
        /// reconnects.</summary>
        public void Subscribe(int[] performers, string convention = Protocol.Unity, bool status = true, bool positions = false)
        {
            var s = new SubscribeCommand { Performers = performers, Convention = convention, Status = status, Positions = positions };
            lock (this) _subscription = s;
            if (State == ConnectionState.Connected) SendSubscribe(s);
        }

        /// <summary>Encode and send a command with a fresh id; returns the id (match it in the
        /// ack / error), or -1 when not connected.</summary>
        public long Send(FipCommand command)
        {
            if (State != ConnectionState.Connected) return -1;
            if (!command.Id.HasValue) command.Id = Session.NextId();
            Socket.Send(ProtocolEncoder.Encode(command));
            return command.Id.Value;
        }

        public long Calibrate(int performer, string pose = "tpose", double countdownS = 3.0, double holdS = 3.0)
        {
            return Send(new CalibrateCommand { Performer = performer, Pose = pose, CountdownS = countdownS, HoldS = holdS });
        }

        public long YawReset(int performer) { return Send(new YawResetCommand { Performer = performer }); }

        public long SetMeasurements(int performer, Measurements m)
        {
            return Send(new SetMeasurementsCommand { Performer = performer, Measurements = m });
        }

        /// <summary>Ping at most every intervalS (the heartbeat calls it; any thread); the pong
        /// gives the round trip.</summary>
        public void PingIfDue(double intervalS = 1.0)
        {
            double now = Now;
            lock (_pingLock)
            {
                if (State != ConnectionState.Connected || now - _lastPingS < intervalS) return;
                _lastPingS = now;
            }
            Send(new PingCommand { TimeUs = (long)(now * 1e6) });
        }
    }
}
