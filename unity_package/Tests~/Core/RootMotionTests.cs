// Root motion handed to the avatar's root (issue 26: the root transform or a CharacterController
// instead of the hips): each Apply's horizontal step comes back as RootDelta in world space
// (the avatar root's rotation applied), the hips keep only the height, a jump is not walked,
// and a gap in the stream (the AvatarDriver going stale) starts afresh.
using System;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class RootMotionTests
    {
        static FrameMessage At(long seq, Vec3 root)
        {
            var f = new FrameMessage { Performer = 0, Seq = seq, TimeUs = seq * 15625, Rotations = MsgPackTests.Identity24() };
            f.HasRootPosition = true;
            f.RootPosition = root;
            return f;
        }

        static double Near(Vec3 a, Vec3 b) { return (a - b).Length; }

        [Test]
        public void TheRootWalksTheHorizontalStepsAndTheHipsKeepTheHeight()
        {
            Vec3[] offsets = MissingBonesTests.HelloOffsets();
            Quat turn = Quat.AxisAngle(new Vec3(0, 1, 0), Math.PI / 2);
            var rig = MissingBonesTests.RigFrom(offsets, new int[0], turn, new Vec3(5, 0, 5));
            var r = new Retargeter(rig.Root, rig.Bones);
            r.CaptureRest();
            var o = new RetargetOptions { RootMotionTo = RootMotionTarget.Root, RootScale = 2.0 };
            Vec3 start = rig.Root.Position;
            for (int i = 0; i < 100; i++)
            {
                r.Apply(MsgPackTests.Identity24(), true, new Vec3(0.01 * i, 0.9, 0.002 * i), o, 1 / 64.0, offsets);
                if (i == 0) Assert.That(r.RootDelta.Length, Is.EqualTo(0.0), "no step on the first frame");
                rig.Root.LocalPosition = rig.Root.LocalPosition + r.RootDelta;   // what FipAvatar does
            }
            // 99 steps of (0.01, 0, 0.002) m, doubled, turned by the root's 90 degrees.
            Vec3 want = start + turn * new Vec3(0.99 * 2, 0, 0.198 * 2);
            Assert.That(Near(rig.Root.Position, want), Is.LessThan(1e-9));
            Assert.That(Near(rig.Bones[0].Position, rig.Root.Position + new Vec3(0, 1.8, 0)), Is.LessThan(1e-9), "hips above the root, at twice 0.9 m");

            // A jump (a server restart, a yaw reset) is not walked; the next step is.
            r.Apply(MsgPackTests.Identity24(), true, new Vec3(3, 0.9, 0), o, 1 / 64.0, offsets);
            Assert.That(r.RootDelta.Length, Is.EqualTo(0.0));
            r.Apply(MsgPackTests.Identity24(), true, new Vec3(3.01, 0.9, 0), o, 1 / 64.0, offsets);
            Assert.That(Near(r.RootDelta, turn * new Vec3(0.02, 0, 0)), Is.LessThan(1e-9));

            // Hips mode never hands anything back.
            o.RootMotionTo = RootMotionTarget.Hips;
            r.Apply(MsgPackTests.Identity24(), true, new Vec3(3.05, 0.9, 0), o, 1 / 64.0, offsets);
            Assert.That(r.RootDelta.Length, Is.EqualTo(0.0));
        }

        [Test]
        public void AfterAGapTheFirstFrameDoesNotJump()
        {
            Vec3[] offsets = MissingBonesTests.HelloOffsets();
            var rig = MissingBonesTests.RigFrom(offsets, new int[0], Quat.Identity, Vec3.Zero);
            var r = new Retargeter(rig.Root, rig.Bones);
            r.CaptureRest();
            var driver = new AvatarDriver(r) { BlendSeconds = 0 };
            var o = new RetargetOptions { RootMotionTo = RootMotionTarget.Root, RootScale = 1.0 };
            var buffer = new PerformerBuffer(0, 0);
            double now = 10;
            for (int i = 0; i < 10; i++)
            {
                now += 1 / 64.0;
                buffer.Push(At(i, new Vec3(0.01 * i, 0.9, 0)), now);
                driver.Update(buffer, now, 1 / 64.0, o, offsets);
            }
            Assert.That(Near(r.RootDelta, new Vec3(0.01, 0, 0)), Is.LessThan(1e-9));
            now += 1.0;   // a second without frames: stale
            driver.Update(buffer, now, 1 / 64.0, o, offsets);
            Assert.That(driver.Receiving, Is.False);
            Assert.That(r.RootDelta.Length, Is.EqualTo(0.0));
            buffer.Push(At(80, new Vec3(0.4, 0.9, 0)), now);   // the performer walked 0.31 m meanwhile
            driver.Update(buffer, now, 1 / 64.0, o, offsets);
            Assert.That(driver.Receiving, Is.True);
            Assert.That(r.RootDelta.Length, Is.EqualTo(0.0), "the gap is not walked in one frame");
        }
    }
}
