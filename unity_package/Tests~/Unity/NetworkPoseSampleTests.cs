// The Network Pose sample end to end against the real server (FIP_LIVE_URL, as .ci/unity-tests.sh
// sets it), without Netcode: a FipConnection drives the local mocap avatar, its FipNetworkPose
// sends PoseCodec messages through the sample's loopback (50 ms late) to a second avatar's
// FipNetworkPose, which drives that avatar. A game loop calls Update and LateUpdate by
// reflection as Unity would, at about 60 Hz. The remote avatar must show the local one's pose
// a little later: at the best-matching earlier moment of the local avatar, every bone within a
// degree in the median frame and 3 degrees in nine frames of ten.
using System;
using System.Collections.Generic;
using System.Diagnostics;
using System.Reflection;
using System.Threading;
using FipBridge.Unity;
using FipBridge.Unity.Samples;
using NUnit.Framework;
using UnityEngine;
using Humanoid = FipBridge.Tests.UnityLayer.StubHumanoid.Humanoid;

namespace FipBridge.Tests.UnityLayer
{
    [TestFixture]
    public class NetworkPoseSampleTests
    {
        static void Call(object o, string method)
        {
            MethodInfo m = o.GetType().GetMethod(method, BindingFlags.Instance | BindingFlags.NonPublic | BindingFlags.Public);
            Assert.That(m, Is.Not.Null, method);
            m.Invoke(o, null);
        }

        static Quat[] Pose(Humanoid h)
        {
            var q = new Quat[24];
            for (int j = 0; j < 24; j++) if (h.Bones[j] != null) q[j] = FipUnityMath.ToCore(h.Bones[j].rotation);
            return q;
        }

        static double Worst(Quat[] a, Quat[] b)
        {
            double w = 0;
            for (int j = 0; j < 22; j++) if (j != 12) w = Math.Max(w, Quat.Angle(a[j], b[j]) * 180 / Math.PI);
            return w;
        }

        [Test]
        public void ARemoteAvatarShowsTheMocapPlayersPoseThroughTheSample()
        {
            string url = Environment.GetEnvironmentVariable("FIP_LIVE_URL");
            if (string.IsNullOrEmpty(url)) Assert.Ignore("FIP_LIVE_URL is not set: no live server (run .ci/unity-tests.sh)");
            Vec3[] offsets = StubHumanoid.CanonicalOffsets();
            var connection = new GameObject("Connection").AddComponent<FipConnection>();
            connection.url = url;
            Humanoid local = StubHumanoid.Build(offsets), remote = StubHumanoid.Build(offsets);
            local.Avatar.connection = connection;
            foreach (Humanoid h in new[] { local, remote }) { h.Avatar.blendSeconds = 0f; Assert.That(h.Avatar.Setup(), Is.True); }
            FipNetworkPose send = local.Root.AddComponent<FipNetworkPose>(), receive = remote.Root.AddComponent<FipNetworkPose>();
            send.isLocalMocapPlayer = true;
            send.loopbackTo = receive;
            send.loopbackLatencyMs = 50f;
            receive.isLocalMocapPlayer = false;
            Call(send, "Awake");
            Call(receive, "Awake");
            connection.Connect();
            var history = new List<KeyValuePair<double, Quat[]>>();
            double worst = 0;
            int compared = 0;
            var errors = new List<double>();
            try
            {
                var clock = Stopwatch.StartNew();
                double last = 0;
                while (clock.Elapsed.TotalSeconds < 30 && compared < 240)
                {
                    double now = clock.Elapsed.TotalSeconds;
                    Time.unscaledDeltaTimeForTests = (float)(now - last);
                    last = now;
                    Call(connection, "Update");   // Unity: every Update, then every LateUpdate
                    Call(send, "Update");
                    Call(receive, "Update");
                    Call(local.Avatar, "LateUpdate");
                    Call(remote.Avatar, "LateUpdate");
                    if (local.Avatar.Receiving) history.Add(new KeyValuePair<double, Quat[]>(now, Pose(local)));
                    if (remote.Avatar.Receiving && history.Count > 60)
                    {
                        Quat[] seen = Pose(remote);
                        double best = double.MaxValue;
                        foreach (var past in history) best = Math.Min(best, Worst(seen, past.Value));
                        worst = Math.Max(worst, best);
                        errors.Add(best);
                        compared++;
                    }
                    Thread.Sleep(16);
                }
                errors.Sort();
                double median = errors.Count > 0 ? errors[errors.Count / 2] : double.NaN, p90 = errors.Count > 0 ? errors[errors.Count * 9 / 10] : double.NaN;
                Console.WriteLine("pose codec: the Network Pose sample on the live server: remote avatar vs the local one's pose at the best-matching earlier moment: median {0:F2} deg, 90th percentile {1:F2}, worst {2:F2} over {3} frames ({4} poses received, {5} B sent)",
                    median, p90, worst, compared, receive.Receiver.Received, send.Sender.BytesSent);
                Assert.That(compared, Is.EqualTo(240), "the remote avatar did not receive: " + connection.LastError);
                Assert.That(receive.Receiver.Rejected, Is.EqualTo(0), receive.Receiver.LastError);
                Assert.That(receive.Receiver.RestOffsets, Is.Not.Null, "the skeleton message");
                // Not the worst: the remote interpolates 30 Hz samples, the local shows 60 Hz, so a
                // fast swing or the demo clip's loop (a jump) shows poses the local never had.
                Assert.That(median, Is.LessThan(1.0));
                Assert.That(p90, Is.LessThan(3.0));
            }
            finally
            {
                connection.Disconnect();
                Time.unscaledDeltaTimeForTests = 0f;
            }
        }
    }
}
