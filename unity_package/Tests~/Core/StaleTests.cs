// Stale frames (issue 26): a buffer with no frame for StaleSeconds has no pose; the session
// drops a performer's frames when the link drops or the server stops listing them; the
// AvatarDriver then holds the last pose or blends back to the rig's own (the Animator's)
// pose, and blends the stream back in when frames return. Clocks are passed in.
using System;
using System.Collections.Generic;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class StaleTests
    {
        const double Deg = Math.PI / 180;
        const double Dt = 1.0 / 64;   // binary fractions: the clock sums exactly

        static bool Sample(PerformerBuffer b, double now)
        {
            var local = new Quat[24];
            Vec3 root; bool hasRoot; FrameMessage newest;
            return b.Sample(now, local, out root, out hasRoot, out newest);
        }

        [Test]
        public void ABufferWithNoFrameForStaleSecondsHasNoPose()
        {
            var b = new PerformerBuffer(0);
            Assert.That(b.StaleSeconds, Is.EqualTo(0.25));
            b.Push(MathTests.Frame(1, 10), 10.0);
            Assert.That(Sample(b, 10.0), Is.True);
            Assert.That(Sample(b, 10.25), Is.True);
            Assert.That(b.IsFresh(10.25), Is.True);
            Assert.That(Sample(b, 10.2501), Is.False);
            Assert.That(b.IsFresh(10.2501), Is.False);
            Assert.That(b.Count, Is.EqualTo(1), "stale is not cleared: a frame arriving resumes");
            b.Push(MathTests.Frame(2, 10), 11.0);
            Assert.That(Sample(b, 11.1), Is.True);
            b.StaleSeconds = 0.05;
            Assert.That(Sample(b, 11.1), Is.False);
            b.StaleSeconds = 0;   // never stale
            Assert.That(Sample(b, 1000), Is.True);
            b.StaleSeconds = double.NaN;
            Assert.That(b.StaleSeconds, Is.EqualTo(0.0));
        }

        [Test]
        public void TheSessionSetsStaleSecondsOnEveryBuffer()
        {
            var s = new FipSession();
            PerformerBuffer before = s.Buffer(0);
            s.StaleSeconds = 0.5;
            Assert.That(before.StaleSeconds, Is.EqualTo(0.5));
            Assert.That(s.Buffer(4).StaleSeconds, Is.EqualTo(0.5), "a buffer made later");
        }

        [Test]
        public void DisconnectingClearsTheBuffersAtOnce()
        {
            var s = new FipSession();
            s.Handle(MathTests.Frame(1, 0), 1.0);
            s.Handle(new FrameMessage { Performer = 3, Seq = 1, TimeUs = 1, Rotations = MsgPackTests.Identity24() }, 1.0);
            Assert.That(s.Buffer(0).Count + s.Buffer(3).Count, Is.EqualTo(2));
            s.OnDisconnected();
            Assert.That(s.Buffer(0).Count + s.Buffer(3).Count, Is.EqualTo(0));
            Assert.That(Sample(s.Buffer(0), 1.0), Is.False);
        }

        static PerformersMessage Performers(params int[] ids)
        {
            var m = new PerformersMessage { Convention = Protocol.Unity };
            foreach (int id in ids) m.Performers.Add(new PerformerInfo { Id = id, Name = "p" + id, RestOffsets = MissingBonesTests.HelloOffsets(), Measurements = new Measurements { Sex = 0, Height = 1.7, Arm = 0.5, Leg = 0.8 } });
            return m;
        }

        [Test]
        public void APerformerTheServerNoLongerListsHasNoPose()
        {
            var s = new FipSession();
            s.Handle(Performers(0, 1), 0);
            for (int id = 0; id < 2; id++)
                s.Handle(new FrameMessage { Performer = id, Seq = 1, TimeUs = 1, Rotations = MsgPackTests.Identity24() }, 1.0);
            byte[] gone = ProtocolEncoder.Encode(Performers(0));   // performer 1 removed
            Assert.That(s.Receive(gone, gone.Length, 1.01), Is.TypeOf<PerformersMessage>(), s.LastDecodeError);
            Assert.That(Sample(s.Buffer(0), 1.02), Is.True, "performer 0 is still listed");
            Assert.That(Sample(s.Buffer(1), 1.02), Is.False, "performer 1 was removed, frames 20 ms old");
            Assert.That(s.PerformerCount, Is.EqualTo(1));
        }

        // ---- AvatarDriver on a stub rig without Neck (the head is placed through a virtual joint) ----

        sealed class Scene
        {
            public MissingBonesTests.Rig Rig;
            public AvatarDriver Driver;
            public PerformerBuffer Buffer = new PerformerBuffer(0, 0);
            public Vec3[] Offsets = MissingBonesTests.HelloOffsets();
            public RetargetOptions Options = new RetargetOptions();
            readonly Quat[] _animRot = new Quat[24];
            readonly Vec3[] _animPos = new Vec3[24];
            public double Now = 100;
            long _seq;

            public Scene()
            {
                Rig = MissingBonesTests.RigFrom(Offsets, new[] { 12 }, Quat.AxisAngle(new Vec3(0, 1, 0), 0.5), new Vec3(1, 0, 2));
                var r = new Retargeter(Rig.Root, Rig.Bones);
                r.CaptureRest();
                Driver = new AvatarDriver(r) { BlendSeconds = 0.125 };   // 8 frames
                // The "Animator's" pose: the rig's pose now with the left elbow bent by 40 deg.
                Rig.Bones[18].Rotation = Quat.AxisAngle(new Vec3(0, 0, 1), 40 * Deg) * Rig.Bones[18].Rotation;
                for (int j = 0; j < 24; j++)
                    if (Rig.Bones[j] != null) { _animRot[j] = ((StubTransform)Rig.Bones[j]).LocalRotation; _animPos[j] = ((StubTransform)Rig.Bones[j]).LocalPosition; }
            }

            /// <summary>What the Animator does before LateUpdate: write its pose (locally).</summary>
            public void Animate()
            {
                for (int j = 0; j < 24; j++)
                    if (Rig.Bones[j] != null) { ((StubTransform)Rig.Bones[j]).LocalRotation = _animRot[j]; ((StubTransform)Rig.Bones[j]).LocalPosition = _animPos[j]; }
            }

            /// <summary>A bone's world rotation in the Animator's pose.</summary>
            public Quat AnimWorld(int j)
            {
                Animate();
                return Rig.Bones[j].Rotation;
            }

            /// <summary>One rendered frame at 64 Hz; a stream frame (elbow at angleDeg) if given.</summary>
            public bool Step(double? angleDeg)
            {
                Now += Dt;
                if (angleDeg.HasValue) Buffer.Push(MathTests.Frame(++_seq, angleDeg.Value), Now);
                Animate();
                return Driver.Update(Buffer, Now, Dt, Options, Offsets);
            }
        }

        static double Angle(Quat a, Quat b) { return Quat.Angle(a, b) / Deg; }

        [Test]
        public void StaleFramesBlendBackToTheAnimatorPoseAndReturningFramesBlendIn()
        {
            var s = new Scene();
            Quat anim = s.AnimWorld(18);
            // Blending in from the Animator's pose: 0.125 s at 64 Hz is 8 frames.
            s.Step(90);
            Assert.That(s.Driver.Receiving, Is.True);
            Assert.That(s.Driver.Weight, Is.EqualTo(1.0 / 8));
            for (int i = 0; i < 7; i++) s.Step(90);
            Assert.That(s.Driver.Weight, Is.EqualTo(1.0));
            s.Step(90);
            Quat live = s.Rig.Bones[18].Rotation;
            Quat want = s.Driver.Retargeter.Target(18, MathTests.Frame(1, 90).Rotations);
            Assert.That(Angle(live, want), Is.LessThan(1e-6), "at weight 1 the bone is the stream's");
            double apart = Angle(live, anim);
            Assert.That(apart, Is.GreaterThan(20));
            Vec3 liveHead = s.Rig.Bones[15].Position;

            // No frame: still the stream's pose until StaleSeconds (0.25 s = 16 frames), then the blend.
            for (int i = 0; i < 16; i++) { s.Step(null); Assert.That(s.Driver.Receiving, Is.True, "frame " + i); }
            Assert.That(Angle(s.Rig.Bones[18].Rotation, live), Is.LessThan(1e-6));
            s.Step(null);
            Assert.That(s.Driver.Receiving, Is.False);
            Assert.That(s.Driver.Weight, Is.EqualTo(7.0 / 8));
            for (int i = 0; i < 3; i++) s.Step(null);
            Assert.That(s.Driver.Weight, Is.EqualTo(0.5));
            Assert.That(Angle(s.Rig.Bones[18].Rotation, anim), Is.EqualTo(apart / 2).Within(1e-6), "half way");
            for (int i = 0; i < 3; i++) Assert.That(s.Step(null), Is.True);
            Assert.That(s.Step(null), Is.False, "blended out: the rig is the Animator's");
            Assert.That(s.Driver.Weight, Is.EqualTo(0.0));
            Assert.That(Angle(s.Rig.Bones[18].Rotation, anim), Is.LessThan(1e-9));
            Assert.That((s.Rig.Bones[15].Position - liveHead).Length, Is.GreaterThan(1e-4), "the head left its placed position");

            // Frames return: blended in again, not snapped.
            s.Step(90);
            Assert.That(s.Driver.Receiving, Is.True);
            Assert.That(Angle(s.Rig.Bones[18].Rotation, anim), Is.EqualTo(apart / 8).Within(1e-6));
        }

        [Test]
        public void HoldKeepsTheLastPoseAndFollowsTheAvatarRoot()
        {
            var s = new Scene();
            s.Driver.Fallback = StaleFallback.Hold;
            s.Driver.BlendSeconds = 0;
            for (int i = 0; i < 5; i++) s.Step(70);
            Quat live = s.Rig.Bones[18].Rotation;
            Vec3 headLive = s.Rig.Bones[15].Position;
            for (int i = 0; i < 60; i++) s.Step(null);   // 1 s without frames; the Animator writes its pose each frame
            Assert.That(s.Driver.Receiving, Is.False);
            Assert.That(s.Driver.Weight, Is.EqualTo(1.0));
            Assert.That(Angle(s.Rig.Bones[18].Rotation, live), Is.LessThan(1e-6));
            Assert.That((s.Rig.Bones[15].Position - headLive).Length, Is.LessThan(1e-9), "the placed head is held too");
            // The player turns and walks: the held pose goes with the avatar root.
            Quat turn = Quat.AxisAngle(new Vec3(0, 1, 0), 90 * Deg);
            Vec3 oldRoot = s.Rig.Root.Position;
            Quat oldRootRot = s.Rig.Root.LocalRotation;
            s.Rig.Root.LocalRotation = turn * oldRootRot;
            s.Rig.Root.LocalPosition = oldRoot + new Vec3(0, 0, 3);
            s.Step(null);
            Assert.That(Angle(s.Rig.Bones[18].Rotation, turn * live), Is.LessThan(1e-6));
            Vec3 want = s.Rig.Root.Position + turn * (headLive - oldRoot);
            Assert.That((s.Rig.Bones[15].Position - want).Length, Is.LessThan(1e-9));
        }

        [Test]
        public void NothingIsWrittenBeforeTheFirstFrameOrAfterAReset()
        {
            var s = new Scene();
            Assert.That(s.Step(null), Is.False);
            Assert.That(s.Driver.Update(null, s.Now, Dt, s.Options, s.Offsets), Is.False);
            s.Driver.Fallback = StaleFallback.Hold;
            s.Step(50);
            Assert.That(s.Driver.HasPose, Is.True);
            s.Driver.Reset();
            s.Buffer.Clear();
            Assert.That(s.Step(null), Is.False, "hold after Reset: nothing to hold");
            Assert.That(s.Driver.Weight, Is.EqualTo(0.0));
        }

        [Test]
        public void MaskedBonesAreNeverTouched()
        {
            var s = new Scene();
            s.Options.Mask = FipBridgeMask(18);
            Quat anim = s.AnimWorld(18);
            for (int i = 0; i < 20; i++) s.Step(90);
            for (int i = 0; i < 20; i++) s.Step(null);
            Assert.That(Angle(s.Rig.Bones[18].Rotation, anim), Is.LessThan(1e-9));
        }

        static bool[] FipBridgeMask(int off)
        {
            var m = new bool[24];
            for (int j = 0; j < 24; j++) m[j] = j != off;
            return m;
        }
    }
}
