// Rigs without optional Humanoid bones, against the server's own forward kinematics: the
// frame_positions vector carries a bent pose (every joint turned 0.1 + 0.05 j rad) and the
// 24 world joint positions the Python server computed for it on the canonical skeleton
// (the hello's rest offsets). A stub rig built on that skeleton, with bones of arbitrary
// rest orientation and some bones left out, must put every bone it has within 1 cm of the
// server's position for that joint.
using System;
using System.Collections.Generic;
using System.IO;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class MissingBonesTests
    {
        public const double Tolerance = 0.01;   // metres

        public sealed class Rig
        {
            public StubTransform Root;
            public IRigTransform[] Bones;
        }

        public static Vec3[] HelloOffsets()
        {
            var hello = (HelloMessage)ProtocolDecoder.Decode(File.ReadAllBytes(Path.Combine(Trees.VectorsDir(), "hello.msgpack")));
            Assert.That(hello.Convention, Is.EqualTo(Protocol.Unity));
            return hello.RestOffsets;
        }

        /// <summary>A rig on these offsets (Unity convention, metres), lacking `missing` and the
        /// hand ends; each bone parented to its nearest present ancestor, with a random rest
        /// rotation as exported rigs have.</summary>
        public static Rig RigFrom(Vec3[] offsets, int[] missing, Quat rootRot, Vec3 rootPos)
        {
            var root = new StubTransform { LocalRotation = rootRot, LocalPosition = rootPos };
            var bones = new StubTransform[24];
            var rest = new Vec3[24];
            var rng = new Random(7);
            for (int j = 0; j < 24; j++)
            {
                int p = Protocol.Parents[j];
                rest[j] = p < 0 ? offsets[j] : rest[p] + offsets[j];
                if (j >= 22 || Array.IndexOf(missing, j) >= 0) continue;
                int a = p;
                while (a >= 0 && bones[a] == null) a = Protocol.Parents[a];
                var b = new StubTransform { Parent = a < 0 ? root : bones[a] };
                b.Rotation = (rootRot * new Quat(rng.NextDouble() - .5, rng.NextDouble() - .5, rng.NextDouble() - .5, rng.NextDouble() - .5)).Normalized();
                b.Position = rootPos + rootRot * rest[j];
                bones[j] = b;
            }
            return new Rig { Root = root, Bones = Array.ConvertAll(bones, b => (IRigTransform)b) };
        }

        static FrameMessage PositionsFrame()
        {
            var f = (FrameMessage)ProtocolDecoder.Decode(File.ReadAllBytes(Path.Combine(Trees.VectorsDir(), "frame_positions.msgpack")));
            Assert.That(f.Positions, Is.Not.Null);
            Assert.That(f.HasRootPosition, Is.True);
            return f;
        }

        /// <summary>Worst distance (m) between the rig's bones and the server's positions.</summary>
        static double WorstError(int[] missing, bool place, out string worstJoint)
        {
            Vec3[] offsets = HelloOffsets();
            FrameMessage f = PositionsFrame();
            Quat rootRot = Quat.AxisAngle(new Vec3(0, 1, 0), 0.7);
            var rootPos = new Vec3(2, 0, -1);
            Rig rig = RigFrom(offsets, missing, rootRot, rootPos);
            var r = new Retargeter(rig.Root, rig.Bones);
            r.CaptureRest();
            r.Apply(f.Rotations, true, f.RootPosition, new RetargetOptions { PlaceChildrenOfMissingBones = place }, 1.0 / 60, offsets);
            double worst = 0;
            worstJoint = "";
            for (int j = 0; j < 22; j++)
            {
                if (rig.Bones[j] == null) continue;
                Vec3 want = rootPos + rootRot * f.Positions[j];
                double e = (rig.Bones[j].Position - want).Length;
                if (e > worst) { worst = e; worstJoint = Protocol.JointNames[j]; }
            }
            return worst;
        }

        static readonly int[][] Rigs = {
            new int[0],               // every bone: the baseline
            new[] { 9 },              // no UpperChest (most rigs)
            new[] { 6, 9 },           // no Chest, no UpperChest
            new[] { 12 },             // no Neck
            new[] { 6, 9, 12 },       // Spine straight to Head and shoulders
            new[] { 9, 12, 13, 14 },  // no UpperChest, Neck or Shoulders (clavicles)
            new[] { 10, 11 },         // no Toes
        };

        [Test]
        public void BonesLandWhereTheServerPutsThemWithinOneCentimetre([Range(0, 6)] int rig)
        {
            string joint;
            double worst = WorstError(Rigs[rig], true, out joint);
            Console.WriteLine("missing bones [{0}]: worst {1:E2} m at {2}", string.Join(",", Array.ConvertAll(Rigs[rig], x => Protocol.HumanoidBones[x])), worst, joint);
            Assert.That(worst, Is.LessThan(Tolerance), "worst at " + joint);
        }

        [Test]
        public void WithoutVirtualJointsTheChildrenAreCentimetresOff()
        {
            // The failure the virtual joints fix, so the test above can fail: no UpperChest,
            // Chest and Neck, children hanging off the Spine unbent.
            string joint;
            double worst = WorstError(new[] { 6, 9, 12 }, false, out joint);
            Console.WriteLine("missing Chest/UpperChest/Neck, no placement: worst {0:F4} m at {1}", worst, joint);
            Assert.That(worst, Is.GreaterThan(3 * Tolerance));
        }

        [Test]
        public void TheRestPoseReproducesItselfOnAnyProportions()
        {
            // An avatar of other proportions (longer torso): identity rotations must leave every
            // bone where the rig has it, virtual joints or not.
            Vec3[] offsets = HelloOffsets();
            var avatar = (Vec3[])offsets.Clone();
            foreach (int j in new[] { 3, 6, 9, 12, 15 }) avatar[j] = avatar[j] * 1.3;
            Quat rootRot = Quat.AxisAngle(new Vec3(0, 1, 0), -0.3);
            var identity = new Quat[24];
            for (int j = 0; j < 24; j++) identity[j] = Quat.Identity;
            foreach (Vec3[] performer in new[] { offsets, null })   // null: the server sent no skeleton
            {
                Rig rig = RigFrom(avatar, new[] { 6, 12 }, rootRot, new Vec3(0, 0, 0));
                var before = new Vec3[24];
                for (int j = 0; j < 22; j++) if (rig.Bones[j] != null) before[j] = rig.Bones[j].Position;
                var r = new Retargeter(rig.Root, rig.Bones);
                r.CaptureRest();
                r.Apply(identity, false, Vec3.Zero, new RetargetOptions(), 1.0 / 60, performer);
                for (int j = 0; j < 22; j++)
                    if (rig.Bones[j] != null) Assert.That((rig.Bones[j].Position - before[j]).Length, Is.LessThan(1e-9), Protocol.JointNames[j]);
                Assert.That(r.IsVirtual(6) && r.IsVirtual(12), Is.True);
                Assert.That(r.IsVirtual(22), Is.False, "the hand ends have no children to place");
            }
        }

        [Test]
        public void OnAnAvatarOfOtherProportionsBonesFollowItsOwnSkeleton([Values(0, 1, 2)] int which)
        {
            // A 20 % longer torso and 10 % shorter legs than the performer's: the virtual joints
            // take the performer's directions at the avatar's scale, so every bone must land where
            // forward kinematics on the avatar's own skeleton (all bones present) puts it. (Exact
            // when a chain through missing joints is scaled evenly; a rig that has no UpperChest
            // carries no trace of where its spine would bend, so uneven chains are estimated.)
            int[][] missing = { new[] { 9 }, new[] { 6, 9, 12 }, new[] { 9, 12, 13, 14 } };
            Vec3[] performer = HelloOffsets();
            var avatar = (Vec3[])performer.Clone();
            for (int j = 0; j < 24; j++)
            {
                bool leg = j == 1 || j == 2 || j == 4 || j == 5 || j == 7 || j == 8 || j == 10 || j == 11;
                if (j > 0) avatar[j] = avatar[j] * (leg ? 0.9 : 1.2);
            }
            FrameMessage f = PositionsFrame();
            Quat rootRot = Quat.AxisAngle(new Vec3(0, 1, 0), 0.7);
            var rootPos = new Vec3(2, 0, -1);
            Rig rig = RigFrom(avatar, missing[which], rootRot, rootPos);
            var r = new Retargeter(rig.Root, rig.Bones);
            r.CaptureRest();
            r.Apply(f.Rotations, true, f.RootPosition, new RetargetOptions(), 1.0 / 60, performer);

            var world = new Quat[24];
            Retargeter.LocalToWorld(f.Rotations, world);
            var fk = new Vec3[24];
            double worst = 0;
            for (int j = 0; j < 22; j++)
            {
                int p = Protocol.Parents[j];
                fk[j] = p < 0 ? f.RootPosition : fk[p] + world[p] * avatar[j];
                if (rig.Bones[j] == null) continue;
                worst = Math.Max(worst, (rig.Bones[j].Position - (rootPos + rootRot * fk[j])).Length);
            }
            Console.WriteLine("missing bones, other proportions [{0}]: worst {1:E2} m", string.Join(",", Array.ConvertAll(missing[which], x => Protocol.HumanoidBones[x])), worst);
            Assert.That(worst, Is.LessThan(Tolerance));
        }

        [Test]
        public void ARigWithoutBonesGetsAClearWarning()
        {
            var none = new bool[24];
            StringAssert.Contains("Optimize Game Objects", Retargeter.RigWarning(none));
            var all = new bool[24];
            for (int j = 0; j < 22; j++) all[j] = true;
            Assert.That(Retargeter.RigWarning(all), Is.Null);
            foreach (int j in new[] { 6, 9, 12, 13, 14, 10, 11 }) all[j] = false;   // optional ones
            Assert.That(Retargeter.RigWarning(all), Is.Null);
            all[15] = false;
            StringAssert.Contains("Head", Retargeter.RigWarning(all));
        }
    }
}
