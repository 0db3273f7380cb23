// Live tests against the real Python server on 127.0.0.1, which .ci/unity-tests.sh starts
// (fip-bridge demo) and stops by pid, with record_frames.py recording the same stream from
// Python. Ignored when FIP_LIVE_URL is unset (the server is not available). The liveness
// test freezes a second server of its own (FIP_LIVE_STOP_URL / FIP_LIVE_STOP_PID) with
// SIGSTOP, so the first one's recording is never disturbed.
using System;
using System.Collections.Generic;
using System.Diagnostics;
using System.IO;
using System.Threading;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class LiveServerTests
    {
        static string Url()
        {
            string url = Environment.GetEnvironmentVariable("FIP_LIVE_URL");
            if (string.IsNullOrEmpty(url)) Assert.Ignore("FIP_LIVE_URL is not set: no live server (run .ci/unity-tests.sh)");
            return url;
        }

        static void WaitFor(Func<bool> done, double seconds, string what)
        {
            var end = DateTime.UtcNow.AddSeconds(seconds);
            while (!done())
            {
                if (DateTime.UtcNow > end) Assert.Fail("timed out after " + seconds + " s waiting for " + what);
                Thread.Sleep(20);
            }
        }

        /// <summary>Events seen so far, drained from the session as the game loop would.</summary>
        sealed class Events
        {
            readonly FipSession _s;
            public readonly List<FipMessage> All = new List<FipMessage>();
            public Events(FipSession s) { _s = s; }
            public List<FipMessage> Poll() { All.AddRange(_s.DrainEvents()); return All; }

            public int IndexOfAck(long id)
            {
                Poll();
                for (int i = 0; i < All.Count; i++)
                {
                    var a = All[i] as AckMessage;
                    if (a != null && a.Id == id) return i;
                }
                return -1;
            }

            public T After<T>(int index, Func<T, bool> match) where T : FipMessage
            {
                Poll();
                for (int i = Math.Max(0, index + 1); i < All.Count; i++)
                {
                    var m = All[i] as T;
                    if (m != null && match(m)) return m;
                }
                return null;
            }
        }

        [Test]
        public void StreamsCommandsAndDecodesExactlyWhatTheServerSent()
        {
            string url = Url();
            var frames = new List<FrameMessage>();
            long modelFrom = long.MaxValue;   // seq from which frames came in the model convention
            using (var client = new FipClient(url))
            {
                client.Session.FrameReceived += f => { lock (frames) frames.Add(f.Clone()); };   // the frame object is reused
                client.Subscribe(null, Protocol.Unity, status: true);
                client.Start();
                var events = new Events(client.Session);
                WaitFor(() => client.Session.Hello != null, 60, "the hello");
                HelloMessage hello = client.Session.Hello;
                Assert.That(hello.ProtocolVersion, Is.EqualTo(Protocol.Version));
                Assert.That(hello.Joints, Is.EqualTo(Protocol.JointNames));
                Assert.That(hello.Parents, Is.EqualTo(Protocol.Parents));
                Assert.That(hello.Performers.Count, Is.GreaterThan(0));
                int performer = hello.Performers[0].Id;

                WaitFor(() => { lock (frames) return frames.Count >= 60; }, 60, "60 frames");

                // set_measurements: acknowledged, then a performers message carrying them.
                long mid = client.SetMeasurements(performer, new Measurements { Sex = 1, Height = 1.80, Arm = 0.55, Leg = 0.86 });
                WaitFor(() => events.IndexOfAck(mid) >= 0, 20, "the set_measurements ack");
                WaitFor(() => events.After<PerformersMessage>(events.IndexOfAck(mid), p => p.Performers.Exists(x => x.Id == performer)) != null, 20, "the performers update");
                PerformerInfo info = client.Session.Performer(performer);
                Assert.That(info.Measurements.Height, Is.EqualTo(1.80).Within(1e-6));
                Assert.That(info.Measurements.Sex, Is.EqualTo(1));

                // calibrate: acknowledged, then calibration events for this performer.
                long cid = client.Calibrate(performer, "tpose", 0.5, 0.5);
                WaitFor(() => events.IndexOfAck(cid) >= 0, 20, "the calibrate ack");
                WaitFor(() => events.After<CalibrationMessage>(events.IndexOfAck(cid), c => c.Performer == performer) != null, 20, "a calibration event");

                // yaw_reset (the inspector's other button): acknowledged.
                long yid = client.YawReset(performer);
                WaitFor(() => events.IndexOfAck(yid) >= 0 || events.After<ErrorMessage>(-1, e => e.Id == yid) != null, 20, "the yaw_reset reply");
                Assert.That(events.IndexOfAck(yid), Is.GreaterThanOrEqualTo(0), "yaw_reset refused");

                // A command the server refuses comes back as its error, with our id.
                var w = new MsgPackWriter();
                w.WriteMapHeader(2); w.Write("type"); w.Write("no_such_command"); w.Write("id"); w.Write(9001);
                client.Socket.Send(w.ToArray());
                WaitFor(() => events.After<ErrorMessage>(-1, e => e.Id == 9001) != null, 20, "the error reply");
                Assert.That(events.After<ErrorMessage>(-1, e => e.Id == 9001).Code, Is.EqualTo(Protocol.UnknownType));

                // Ping: a round trip is measured.
                client.PingIfDue(0);
                WaitFor(() => client.Session.RoundTripMs > 0, 20, "a pong");

                // Switch to the model convention: the session converts, so what comes out must
                // still equal the unity frames the Python client records.
                client.Subscribe(null, Protocol.Model, status: true);
                WaitFor(() => client.Session.Convention == Protocol.Model, 20, "the subscribe ack");
                lock (frames) modelFrom = frames.Count == 0 ? 0 : frames[frames.Count - 1].Seq + 1;
                int target;
                lock (frames) target = frames.Count + 60;
                WaitFor(() => { lock (frames) return frames.Count >= target; }, 60, "60 model-convention frames");
                Assert.That(client.Session.DecodeErrors, Is.EqualTo(0), client.Session.LastDecodeError);
                client.Stop();
            }

            string record = Environment.GetEnvironmentVariable("FIP_LIVE_RECORD");
            if (string.IsNullOrEmpty(record)) Assert.Fail("FIP_LIVE_RECORD is not set: nothing to compare with");
            long lastSeq;
            lock (frames) lastSeq = frames[frames.Count - 1].Seq;
            Dictionary<string, JsonObject> reference = null;
            WaitFor(() => { reference = ReadRecord(record); return reference.ContainsKey("0:" + lastSeq) || reference.Count > 100000; }, 20, "the Python recording to reach seq " + lastSeq);

            int matched = 0, matchedModel = 0;
            foreach (FrameMessage f in frames)
            {
                JsonObject want;
                if (!reference.TryGetValue(f.Performer + ":" + f.Seq, out want)) continue;
                var rot = (List<object>)want["rotations"];
                Assert.That(rot.Count, Is.EqualTo(96));
                for (int j = 0; j < 24; j++)
                {
                    Quat q = f.Rotations[j];
                    double[] got = { q.W, q.X, q.Y, q.Z };
                    // float32 on the wire: equal bit for bit as float32 (the model convention's
                    // sign flips are exact). Compared as float because mono's double.Parse of
                    // Python's 17-digit repr can be one double-ulp off.
                    for (int k = 0; k < 4; k++)
                        Assert.That((float)got[k], Is.EqualTo((float)Convert.ToDouble(rot[4 * j + k])), "seq " + f.Seq + " joint " + j);
                }
                var rootWant = want["root_position"] as List<object>;
                Assert.That(f.HasRootPosition, Is.EqualTo(rootWant != null));
                if (rootWant != null)
                    Assert.That(new[] { (float)f.RootPosition.X, (float)f.RootPosition.Y, (float)f.RootPosition.Z },
                                Is.EqualTo(new[] { (float)Convert.ToDouble(rootWant[0]), (float)Convert.ToDouble(rootWant[1]), (float)Convert.ToDouble(rootWant[2]) }));
                Assert.That(f.Flags, Is.EqualTo(Convert.ToInt32(want["flags"])));
                Assert.That(f.TimeUs, Is.EqualTo(Convert.ToInt64(want["t_us"])));
                matched++;
                if (f.Seq >= modelFrom) matchedModel++;
            }
            Assert.That(matched, Is.GreaterThanOrEqualTo(60), "frames found in both the C# and the Python recording");
            Assert.That(matchedModel, Is.GreaterThanOrEqualTo(30), "model-convention frames compared");
        }

        static Dictionary<string, JsonObject> ReadRecord(string path)
        {
            var d = new Dictionary<string, JsonObject>();
            if (!File.Exists(path)) return d;
            string text;
            using (var fs = new FileStream(path, FileMode.Open, FileAccess.Read, FileShare.ReadWrite))
            using (var r = new StreamReader(fs)) text = r.ReadToEnd();
            foreach (string line in text.Split('\n'))
            {
                if (!line.EndsWith("}")) continue;   // the last line may be half written
                var o = (JsonObject)MiniJson.Parse(line);
                d[o["performer"] + ":" + o["seq"]] = o;
            }
            return d;
        }

        [Test]
        public void OversizedMessagesCloseAndTheClientReconnects()
        {
            // A 1 KiB limit is below the server's hello: each connection is closed with 1009
            // and re-opened after the backoff, which is what happens after a server restart.
            string url = Url();
            using (var client = new FipClient(url, null, 1024))
            {
                client.Socket.Backoff.InitialSeconds = 0.05;
                client.Socket.Backoff.MaxSeconds = 0.2;
                var reasons = new List<string>();
                client.Socket.StateChanged += (state, why) => { if (state == ConnectionState.WaitingToReconnect) lock (reasons) reasons.Add(why); };
                client.Start();
                WaitFor(() => client.Socket.Connects >= 3 && client.Socket.OversizedMessages >= 2, 60, "three connections");
                // The reason comes with each drop (LastError is "" again while the next connection is up).
                lock (reasons) Assert.That(reasons.Exists(r => r.Contains("larger than 1024")), Is.True, string.Join(" | ", reasons.ToArray()));
            }
        }
    
        [Test]
        public void DecodingLiveFramesAllocatesNothing()
        {
            // The receive thread itself, on the real server's bytes: the socket's handler runs
            // the session's decode, and the runtime counts what that thread allocated.
            string url = Url();
            var session = new FipSession();
            long measured = 0, bytes = 0, seen = 0;
            using (var socket = new FipWebSocketClient(url))
            {
                socket.MessageReceived += (data, count) =>
                {
                    long before = GC.GetAllocatedBytesForCurrentThread();
                    FipMessage m = session.Receive(data, count, FipClient.Now);
                    long after = GC.GetAllocatedBytesForCurrentThread();
                    if (!(m is FrameMessage)) return;
                    if (Interlocked.Increment(ref seen) <= 120) return;   // warm-up: buffers fill, JIT
                    Interlocked.Add(ref bytes, after - before);
                    Interlocked.Increment(ref measured);
                };
                socket.Start();
                WaitFor(() => Interlocked.Read(ref measured) >= 300, 60, "300 measured frames");
                socket.Stop();
            }
            double perFrame = Interlocked.Read(ref bytes) / (double)Interlocked.Read(ref measured);
            Console.WriteLine("alloc: live server frames decoded on the receive thread: {0:F2} B per frame over {1} frames", perFrame, measured);
            Assert.That(session.DecodeErrors, Is.EqualTo(0), session.LastDecodeError);
            Assert.That(perFrame, Is.LessThan(AllocationTests.MaxBytesPerFrame));
        }

        [Test]
        public void PositionsCanBeSubscribed()
        {
            // subscribe {positions: true}: the server's world joint positions come with each
            // frame; they are forward kinematics on the performer's skeleton, so each bone keeps
            // its rest length, and the pelvis is the root position.
            string url = Url();
            FrameMessage got = null;
            using (var client = new FipClient(url))
            {
                client.Session.FrameReceived += f => { if (f.Positions != null) lock (this) got = f.Clone(); };
                client.Subscribe(null, Protocol.Unity, false, positions: true);
                client.Start();
                WaitFor(() => { lock (this) return got != null; }, 60, "a frame with positions");
                Vec3[] rest = client.Session.RestOffsets(got.Performer);
                Assert.That(rest, Is.Not.Null);
                for (int j = 1; j < 24; j++)
                {
                    double bone = (got.Positions[j] - got.Positions[Protocol.Parents[j]]).Length;
                    Assert.That(bone, Is.EqualTo(rest[j].Length).Within(1e-3), Protocol.JointNames[j]);
                }
                if (got.HasRootPosition) Assert.That((got.Positions[0] - got.RootPosition).Length, Is.LessThan(1e-5));
                client.Stop();
            }
        }

        [Test]
        public void PauseClosesTheLinkAndResumeReconnects()
        {
            string url = Url();
            long frames = 0;
            using (var client = new FipClient(url))
            {
                client.Session.FrameReceived += f => Interlocked.Increment(ref frames);
                client.Start();
                WaitFor(() => Interlocked.Read(ref frames) >= 10, 60, "frames");
                var pausing = Stopwatch.StartNew();
                client.Pause();
                Assert.That(pausing.Elapsed.TotalSeconds, Is.LessThan(0.5), "Pause (OnApplicationPause) must not hold the main thread");
                Assert.That(client.State, Is.EqualTo(ConnectionState.Stopped));
                Assert.That(client.Paused, Is.True);
                long atPause = Interlocked.Read(ref frames);
                Thread.Sleep(300);
                Assert.That(Interlocked.Read(ref frames), Is.LessThanOrEqualTo(atPause + 2), "frames kept coming while paused");
                client.Resume();
                WaitFor(() => client.Socket.Connects >= 2 && Interlocked.Read(ref frames) > atPause + 10, 30, "frames after resume");
                // Commands go out on the new socket (not a stale one from before the pause).
                var events = new List<FipMessage>();
                int performer = client.Session.PerformerIdAt(0);
                long id = client.YawReset(performer);
                Assert.That(id, Is.GreaterThan(0));
                WaitFor(() => { events.AddRange(client.Session.DrainEvents()); return events.Exists(e => e is AckMessage && ((AckMessage)e).Id == id); }, 20, "the yaw_reset ack after resume");
                Assert.That(events.Exists(e => e is ConnectionMessage && ((ConnectionMessage)e).State == ConnectionState.Stopped && ((ConnectionMessage)e).Reason == "paused"), Is.True);
                Assert.That(events.FindAll(e => e is ConnectionMessage && ((ConnectionMessage)e).State == ConnectionState.Connected).Count, Is.EqualTo(2));
                client.Stop();
            }
        }

        static void Signal(string pid, string signal)
        {
            using (Process p = Process.Start(new ProcessStartInfo("kill", "-" + signal + " " + pid) { UseShellExecute = false }))
                p.WaitForExit();
        }

        [Test]
        public void AFrozenServerIsNoticedWithinTheDeadlineAndTheClientRecovers()
        {
            // SIGSTOP freezes the server with its sockets open: TCP stays up, nothing arrives.
            // The watchdog must drop the link within LivenessTimeoutSeconds (plus its 0.25 s tick
            // and scheduling slack), and after SIGCONT the client must reconnect by itself.
            string url = Environment.GetEnvironmentVariable("FIP_LIVE_STOP_URL");
            string pid = Environment.GetEnvironmentVariable("FIP_LIVE_STOP_PID");
            if (string.IsNullOrEmpty(url) || string.IsNullOrEmpty(pid)) Assert.Ignore("FIP_LIVE_STOP_URL / FIP_LIVE_STOP_PID not set (run .ci/unity-tests.sh)");
            long frames = 0;
            using (var client = new FipClient(url))
            {
                double deadline = client.Socket.LivenessTimeoutSeconds;
                Assert.That(deadline, Is.InRange(2.0, 5.0), "the default deadline: a few seconds");
                client.Session.FrameReceived += f => Interlocked.Increment(ref frames);
                client.Start();
                WaitFor(() => Interlocked.Read(ref frames) >= 30, 60, "30 frames");
                var clock = Stopwatch.StartNew();
                double noticed, recovered;
                try
                {
                    Signal(pid, "STOP");
                    WaitFor(() => client.State != ConnectionState.Connected, deadline + 3, "the client to notice the frozen server");
                    noticed = clock.Elapsed.TotalSeconds;
                    Assert.That(client.Socket.LivenessTimeouts, Is.EqualTo(1));
                    StringAssert.Contains("no message from the server", client.Socket.LastError);
                    Thread.Sleep(1000);
                    Assert.That(client.State, Is.Not.EqualTo(ConnectionState.Connected), "connected to a frozen server?");
                }
                finally
                {
                    Signal(pid, "CONT");
                }
                clock.Restart();
                long atResume = Interlocked.Read(ref frames);
                WaitFor(() => client.Socket.Connects >= 2 && Interlocked.Read(ref frames) >= atResume + 30, 30, "frames after SIGCONT");
                recovered = clock.Elapsed.TotalSeconds;
                Console.WriteLine("liveness: frozen server noticed after {0:F2} s (deadline {1} s); streaming again {2:F2} s after SIGCONT", noticed, deadline, recovered);
                Assert.That(noticed, Is.LessThanOrEqualTo(deadline + 1.0), "noticed too late");
                Assert.That(noticed, Is.GreaterThanOrEqualTo(deadline - 0.5), "dropped before the deadline");

                var events = client.Session.DrainEvents();
                var states = events.FindAll(e => e is ConnectionMessage).ConvertAll(e => (ConnectionMessage)e);
                Assert.That(states.Exists(c => c.State == ConnectionState.WaitingToReconnect && c.Reason.Contains("no message from the server")), Is.True, "a reconnect event with the reason");
                Assert.That(states[states.Count - 1].State, Is.EqualTo(ConnectionState.Connected));
                Assert.That(client.Session.DecodeErrors, Is.EqualTo(0), client.Session.LastDecodeError);
                client.Stop();
            }
        }
    }
}
