// Garbage per frame, counted by the runtime (GC.GetAllocatedBytesForCurrentThread under
// mono): decoding a server frame into the session's buffers, and the render side (sample,
// retarget, drain events), must allocate nothing in steady state, so a Quest or phone never
// collects garbage because of mocap. The limit is < 64 B per frame (noise from the runtime
// itself, e.g. a lazily grown internal table, is allowed; a FrameMessage alone is ~1 KB).
using System;
using System.Collections.Generic;
using System.IO;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class AllocationTests
    {
        public const double MaxBytesPerFrame = 64;

        static byte[] Vector(string name)
        {
            return File.ReadAllBytes(Path.Combine(Trees.VectorsDir(), name + ".msgpack"));
        }

        /// <summary>n encodings of the vector frame with consecutive seq and t_us (60 Hz).</summary>
        static byte[][] Frames(string vector, int n, int performer = 0)
        {
            var f = (FrameMessage)ProtocolDecoder.Decode(Vector(vector));
            var all = new byte[n][];
            for (int i = 0; i < n; i++)
            {
                f.Performer = performer;
                f.Seq = 1000 + i;
                f.TimeUs = 1000000 + i * 16667L;
                all[i] = ProtocolEncoder.Encode(f);
            }
            return all;
        }

        /// <summary>Bytes allocated per call of `each` over frames[warmup..], this thread.</summary>
        static double BytesPerFrame(byte[][] frames, int warmup, Action<byte[], int> each)
        {
            for (int i = 0; i < warmup; i++) each(frames[i], i);
            long before = GC.GetAllocatedBytesForCurrentThread();
            for (int i = warmup; i < frames.Length; i++) each(frames[i], i);
            long after = GC.GetAllocatedBytesForCurrentThread();
            return (after - before) / (double)(frames.Length - warmup);
        }

        static FipSession SessionWithHello()
        {
            var s = new FipSession();
            byte[] hello = Vector("hello");
            Assert.That(s.Receive(hello, hello.Length, 0), Is.TypeOf<HelloMessage>());
            return s;
        }

        [Test]
        public void TheAllocationCounterWorksHere()
        {
            // Guard against a runtime whose counter always reads 0 (the tests below would pass
            // vacuously): one known allocation must show.
            long before = GC.GetAllocatedBytesForCurrentThread();
            var keep = new byte[4096];
            long after = GC.GetAllocatedBytesForCurrentThread();
            Assert.That(after - before, Is.GreaterThanOrEqualTo(4096));
            GC.KeepAlive(keep);
        }

        [Test]
        public void DecodingFramesIntoTheSessionAllocatesNothing([Values("frame_unity", "frame_no_root", "frame_positions")] string vector)
        {
            FipSession s = SessionWithHello();
            long received = 0;
            s.FrameReceived += f => received++;
            byte[][] frames = Frames(vector, 2200);
            double perFrame = BytesPerFrame(frames, 200, (b, i) => s.Receive(b, b.Length, 1.0 + i / 60.0));
            Console.WriteLine("alloc: decode {0} ({1} B) into the session: {2:F2} B per frame", vector, frames[0].Length, perFrame);
            Assert.That(s.DecodeErrors, Is.EqualTo(0), s.LastDecodeError);
            Assert.That(received, Is.EqualTo(2200));
            Assert.That(s.Buffer(0).FramesReceived, Is.EqualTo(2200));
            Assert.That(perFrame, Is.LessThan(MaxBytesPerFrame));
        }

        [Test]
        public void DecodingModelConventionFramesAllocatesNothing()
        {
            FipSession s = SessionWithHello();
            SubscribeCommand sub = s.Subscribe(new SubscribeCommand { Convention = Protocol.Model, Positions = true });
            byte[] ack = ProtocolEncoder.Encode(new AckMessage { Id = sub.Id, Request = "subscribe" });
            s.Receive(ack, ack.Length, 0.5);
            Assert.That(s.Convention, Is.EqualTo(Protocol.Model));
            byte[][] frames = Frames("frame_positions", 2200);
            double perFrame = BytesPerFrame(frames, 200, (b, i) => s.Receive(b, b.Length, 1.0 + i / 60.0));
            Console.WriteLine("alloc: decode model-convention frames with positions: {0:F2} B per frame", perFrame);
            Assert.That(perFrame, Is.LessThan(MaxBytesPerFrame));
            // ... and the in-place conversion is the conversion.
            var sent = (FrameMessage)ProtocolDecoder.Decode(frames[frames.Length - 1]);
            FrameMessage got = s.Buffer(0).Latest;
            for (int j = 0; j < 24; j++) Assert.That(Quat.Angle(got.Rotations[j], sent.Rotations[j].MirrorX()), Is.LessThan(1e-6));
            Assert.That((got.Positions[5] - sent.Positions[5].ModelToUnity()).Length, Is.LessThan(1e-9));
        }

        [Test]
        public void SeveralPerformersAllocateNothingEither()
        {
            FipSession s = SessionWithHello();
            byte[][] a = Frames("frame_unity", 1100, 0), b = Frames("frame_unity", 1100, 1);
            var both = new byte[2200][];
            for (int i = 0; i < 1100; i++) { both[2 * i] = a[i]; both[2 * i + 1] = b[i]; }
            double perFrame = BytesPerFrame(both, 200, (m, i) => s.Receive(m, m.Length, 1.0 + i / 120.0));
            Console.WriteLine("alloc: two performers interleaved: {0:F2} B per frame", perFrame);
            Assert.That(perFrame, Is.LessThan(MaxBytesPerFrame));
        }

        [Test]
        public void TheOneShotDecoderStillAllocatesAFreshMessage()
        {
            // What ProtocolDecoder.Decode costs per frame (for tools and tests), to show what
            // the session's reused decoder saves; the messages must be distinct objects.
            byte[][] frames = Frames("frame_unity", 300);
            FrameMessage first = null, last = null;
            double perFrame = BytesPerFrame(frames, 100, (b, i) => { last = (FrameMessage)ProtocolDecoder.Decode(b); if (first == null) first = last; });
            Console.WriteLine("alloc: one-shot ProtocolDecoder.Decode: {0:F0} B per frame", perFrame);
            Assert.That(first, Is.Not.SameAs(last));
            Assert.That(perFrame, Is.GreaterThan(MaxBytesPerFrame));
        }

        [Test]
        public void TheRenderSideAllocatesNothing()
        {
            // What FipAvatar.LateUpdate and FipConnection.Update do per rendered frame: sample
            // the buffer and retarget through the AvatarDriver (a rig missing UpperChest and
            // Neck), drain events into a reused list; with a status event now and then, and
            // a 0.5 s gap in the stream: stale, blended out to the rig's pose, blended back in.
            FipSession s = SessionWithHello();
            s.DelaySeconds = 1.0 / 30;
            byte[][] frames = Frames("frame_unity", 2200);
            byte[] status = Vector("status");
            var rig = MissingBonesTests.RigFrom(MissingBonesTests.HelloOffsets(), new[] { 9, 12 }, Quat.AxisAngle(new Vec3(0, 1, 0), 0.4), new Vec3(1, 0, 2));
            var r = new Retargeter(rig.Root, rig.Bones);
            r.CaptureRest();
            var driver = new AvatarDriver(r) { BlendSeconds = 0.2 };
            var options = new RetargetOptions { SmoothingSeconds = 0.05 };
            var events = new List<FipMessage>(16);
            Vec3[] offsets = s.RestOffsets(0);
            int drained = 0, stale = 0, blending = 0;
            double perFrame = BytesPerFrame(frames, 200, (b, i) =>
            {
                double now = 1.0 + i / 60.0;
                bool gap = i >= 1000 && i < 1030;
                if (!gap) s.Receive(b, b.Length, now);
                if (i % 60 == 0) s.Receive(status, status.Length, now);
                driver.Update(s.Buffer(0), now, 1.0 / 60, options, offsets);
                if (!driver.Receiving) stale++;
                if (driver.Weight > 0 && driver.Weight < 1) blending++;
                drained += s.DrainEvents(events);
            });
            Console.WriteLine("alloc: receive + sample + retarget (with a stale gap) + drain events: {0:F2} B per frame", perFrame);
            Assert.That(drained, Is.GreaterThanOrEqualTo(30), "status events drained");
            Assert.That(stale, Is.InRange(10, 16), "frames without a fresh pose in the 0.5 s gap (0.25 s stale timeout)");
            Assert.That(blending, Is.GreaterThanOrEqualTo(20), "frames blending out and in");
            Assert.That(perFrame, Is.LessThan(MaxBytesPerFrame));
        }

        [Test]
        public void TheReusedFrameNeverCarriesFieldsOver()
        {
            // positions, then none; a root, then nil: the reused frame must equal a fresh decode.
            var d = new MessageDecoder();
            foreach (string name in new[] { "frame_positions", "frame_unity", "frame_no_root", "frame_positions", "frame_model", "frame_no_root" })
            {
                byte[] b = Vector(name);
                var got = (FrameMessage)d.Decode(b, 0, b.Length, 1 << 20);
                var fresh = (FrameMessage)ProtocolDecoder.Decode(b);
                Assert.That(got, Is.SameAs(d.Frame));
                Assert.That(got.HasRootPosition, Is.EqualTo(fresh.HasRootPosition), name);
                Assert.That(got.Positions == null, Is.EqualTo(fresh.Positions == null), name);
                Assert.That(got.Flags, Is.EqualTo(fresh.Flags), name);
                Assert.That(got.RootPosition.X, Is.EqualTo(fresh.RootPosition.X), name);
                for (int j = 0; j < 24; j++) Assert.That(got.Rotations[j].W, Is.EqualTo(fresh.Rotations[j].W), name);
                if (fresh.Positions != null)
                    for (int j = 0; j < 24; j++) Assert.That(got.Positions[j].Y, Is.EqualTo(fresh.Positions[j].Y), name);
            }
        }
    }
}
