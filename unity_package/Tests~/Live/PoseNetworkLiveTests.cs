// The compact pose encoding on the real server's frames (issue 26): every frame of a live
// `fip-bridge demo` (FIP_LIVE_URL) through PoseCodec and back: its size and worst error on
// real motion (required: < 0.2 deg), and the same frames through a PoseSender, a loopback
// transport and a PoseReceiver arriving in order with nothing refused.
using System;
using System.Collections.Generic;
using System.Threading;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class PoseNetworkLiveTests
    {
        sealed class Loopback : IPoseTransport
        {
            public PoseReceiver To;
            public void Send(byte[] data, int offset, int count) { To.Receive(data, offset, count, FipClient.Now); }
        }

        [Test]
        public void LiveFramesSurviveTheCompactEncoding()
        {
            string url = Environment.GetEnvironmentVariable("FIP_LIVE_URL");
            if (string.IsNullOrEmpty(url)) Assert.Ignore("FIP_LIVE_URL is not set: no live server (run .ci/unity-tests.sh)");
            var frames = new List<FrameMessage>();
            using (var client = new FipClient(url))
            {
                client.Session.FrameReceived += f => { lock (frames) if (frames.Count < 240) frames.Add(f.Clone()); };
                client.Start();
                var end = DateTime.UtcNow.AddSeconds(60);
                while (true)
                {
                    lock (frames) if (frames.Count >= 240) break;
                    if (DateTime.UtcNow > end) Assert.Fail("240 live frames did not arrive in 60 s: " + client.Socket.LastError);
                    Thread.Sleep(20);
                }
                client.Stop();
            }
            var buf = new byte[PoseCodec.MaxPoseBytes];
            var got = new FrameMessage();
            double worst = 0;
            int size = 0;
            string error;
            var loop = new Loopback { To = new PoseReceiver() };
            var sender = new PoseSender(loop) { RateHz = 0 };
            foreach (FrameMessage f in frames)
            {
                size = PoseCodec.Encode(f, buf, 0);
                Assert.That(PoseCodec.TryDecode(buf, 0, size, got, out error), Is.True, error);
                for (int j = 0; j < PoseCodec.Joints; j++) worst = Math.Max(worst, Quat.Angle(got.Rotations[j], f.Rotations[j]) * 180 / Math.PI);
                Assert.That(got.Seq, Is.EqualTo(f.Seq));
                Assert.That(got.HasRootPosition, Is.EqualTo(f.HasRootPosition));
                if (f.HasRootPosition) Assert.That((got.RootPosition - f.RootPosition).Length, Is.LessThan(1e-4));
                Assert.That(sender.Send(f, FipClient.Now), Is.True);
            }
            Console.WriteLine("pose codec: {0} live frames: {1} bytes each (the server's msgpack: {2}); worst rotation error {3:F4} deg",
                frames.Count, size, ProtocolEncoder.Encode(frames[0]).Length, worst);
            Assert.That(worst, Is.LessThan(0.2));
            Assert.That(loop.To.Received, Is.EqualTo(frames.Count));
            Assert.That(loop.To.Rejected, Is.EqualTo(0), loop.To.LastError);
            Assert.That(loop.To.Buffer.FramesOutOfOrder, Is.EqualTo(0));
        }
    }
}
