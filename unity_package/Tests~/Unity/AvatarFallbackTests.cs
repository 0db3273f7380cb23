// FipAvatar on a stub Humanoid (GameObjects, a Transform hierarchy, an Animator whose bone map
// the test fills; no Neck, so the head is placed through a virtual joint): Setup through the
// Animator, stale frames blending back to the Animator's pose (with and without a
// controller), Hold, the stored T-pose reaching bones only (never a prop with a bone's
// name), and OnDisable putting back every bone it moved. LateUpdate and OnDisable
// are invoked by reflection as Unity invokes them; frames come through SetSource.
using System;
using System.Collections.Generic;
using System.Reflection;
using System.Threading;
using FipBridge.Unity;
using NUnit.Framework;
using UnityEngine;
using Humanoid = FipBridge.Tests.UnityLayer.StubHumanoid.Humanoid;

namespace FipBridge.Tests.UnityLayer
{
    [TestFixture]
    public class AvatarFallbackTests
    {
        const int Neck = 12, Head = 15, LeftElbow = 18;

        static void Call(object o, string method)
        {
            MethodInfo m = o.GetType().GetMethod(method, BindingFlags.Instance | BindingFlags.NonPublic | BindingFlags.Public);
            Assert.That(m, Is.Not.Null, method);
            m.Invoke(o, null);
        }

        static double Angle(Quaternion a, Quaternion b) { return Quat.Angle(FipUnityMath.ToCore(a), FipUnityMath.ToCore(b)) * 180 / Math.PI; }
        static double Distance(Vector3 a, Vector3 b) { return (FipUnityMath.ToCore(a) - FipUnityMath.ToCore(b)).Length; }

        /// <summary>Worst difference between the rig's local pose and h's recorded one.</summary>
        static void AtRecordedPose(Humanoid h, string why, double tolDeg = 0.01, double tolM = 1e-5)
        {
            for (int j = 0; j < 24; j++)
            {
                if (h.Bones[j] == null) continue;
                Assert.That(Angle(h.Bones[j].localRotation, h.Rot[j]), Is.LessThan(tolDeg), why + ": " + Protocol.JointNames[j] + " rotation");
                Assert.That(Distance(h.Bones[j].localPosition, h.Pos[j]), Is.LessThan(tolM), why + ": " + Protocol.JointNames[j] + " position");
            }
        }

        static FrameMessage Bent(long seq)
        {
            var f = new FrameMessage { Performer = 0, Seq = seq, TimeUs = seq * 16667, Rotations = new Quat[24] };
            for (int j = 0; j < 24; j++) f.Rotations[j] = Quat.Identity;
            f.Rotations[Neck] = Quat.AxisAngle(new Vec3(1, 0, 0), 0.6);   // the missing neck bent: the head is placed elsewhere
            f.Rotations[LeftElbow] = Quat.AxisAngle(new Vec3(0, 1, 0), 1.2);
            return f;
        }

        sealed class Driven
        {
            public Humanoid H;
            public PerformerBuffer Buffer = new PerformerBuffer(0, 0);
            long _seq;
            public Driven(Humanoid h, Vec3[] offsets) { H = h; h.Avatar.SetSource(Buffer, offsets); }
            /// <summary>n rendered frames at 60 Hz, each with a stream frame when live.</summary>
            public void Frames(int n, bool live, Action animator = null)
            {
                for (int i = 0; i < n; i++)
                {
                    if (live) Buffer.Push(Bent(++_seq), FipClient.Now);
                    if (animator != null) animator();
                    Call(H.Avatar, "LateUpdate");
                }
            }
        }

        [SetUp]
        public void SetUp() { Time.unscaledDeltaTimeForTests = 1f / 60; }

        [TearDown]
        public void TearDown() { Time.unscaledDeltaTimeForTests = 0f; }

        [Test]
        public void SetupFindsTheBonesThroughTheAnimator()
        {
            Vec3[] offsets = StubHumanoid.CanonicalOffsets();
            Humanoid h = StubHumanoid.Build(offsets);
            Assert.That(h.Avatar.Setup(), Is.True);
            StringAssert.StartsWith("21 of 22 bones", h.Avatar.BonesSummary);
            StringAssert.Contains("virtual joints: Neck", h.Avatar.BonesSummary);
        }

        [Test]
        public void WithoutAControllerStaleFramesBlendBackToThePoseTheAvatarHad()
        {
            Vec3[] offsets = StubHumanoid.CanonicalOffsets();
            Humanoid h = StubHumanoid.Build(offsets);
            Assert.That(h.Avatar.Setup(), Is.True);
            h.Avatar.blendSeconds = 0.1f;   // 6 frames at 60 Hz
            var d = new Driven(h, offsets);
            d.Frames(10, true);
            Assert.That(h.Avatar.Receiving, Is.True);
            Assert.That(h.Avatar.Weight, Is.EqualTo(1f));
            Assert.That(Angle(h.Bones[LeftElbow].localRotation, h.Rot[LeftElbow]), Is.GreaterThan(30), "the stream bent the elbow");
            Assert.That(Distance(h.Bones[Head].localPosition, h.Pos[Head]), Is.GreaterThan(0.01), "the placed head moved");

            Thread.Sleep(300);   // past the 0.25 s stale timeout
            d.Frames(1, false);
            Assert.That(h.Avatar.Receiving, Is.False);
            Assert.That(h.Avatar.Weight, Is.LessThan(1f).And.GreaterThan(0f), "blending, not snapped");
            d.Frames(6, false);
            Assert.That(h.Avatar.Weight, Is.EqualTo(0f));
            AtRecordedPose(h, "blended back");
        }

        [Test]
        public void WithAControllerTheBlendEndsOnTheAnimatorsPoseAndPlacedBonesGoBack()
        {
            Vec3[] offsets = StubHumanoid.CanonicalOffsets();
            Humanoid h = StubHumanoid.Build(offsets);
            h.Animator.runtimeAnimatorController = new RuntimeAnimatorController();
            Assert.That(h.Avatar.Setup(), Is.True);
            h.Avatar.blendSeconds = 0.1f;
            // The Animator's clip: the right knee bent; it writes rotations only, every frame.
            Quaternion knee = FipUnityMath.ToUnity(Quat.AxisAngle(new Vec3(1, 0, 0), -0.8)) * h.Rot[5];
            Action animate = () => { for (int j = 0; j < 24; j++) if (h.Bones[j] != null) h.Bones[j].localRotation = j == 5 ? knee : h.Rot[j]; };
            var d = new Driven(h, offsets);
            d.Frames(10, true, animate);
            Assert.That(Distance(h.Bones[Head].localPosition, h.Pos[Head]), Is.GreaterThan(0.01));
            Thread.Sleep(300);
            d.Frames(8, false, animate);
            Assert.That(h.Avatar.Receiving, Is.False);
            h.Rot[5] = knee;   // what the Animator's pose is
            AtRecordedPose(h, "the Animator's pose, the placed head at its own offset");
        }

        [Test]
        public void HoldKeepsTheLastPoseWhileTheAnimatorWrites()
        {
            Vec3[] offsets = StubHumanoid.CanonicalOffsets();
            Humanoid h = StubHumanoid.Build(offsets);
            h.Animator.runtimeAnimatorController = new RuntimeAnimatorController();
            Assert.That(h.Avatar.Setup(), Is.True);
            h.Avatar.whenStale = StaleFallback.Hold;
            h.Avatar.blendSeconds = 0f;
            Action animate = () => { for (int j = 0; j < 24; j++) if (h.Bones[j] != null) h.Bones[j].localRotation = h.Rot[j]; };
            var d = new Driven(h, offsets);
            d.Frames(3, true, animate);
            Quaternion elbow = h.Bones[LeftElbow].rotation;
            Vector3 head = h.Bones[Head].position;
            Thread.Sleep(300);
            d.Frames(30, false, animate);
            Assert.That(h.Avatar.Receiving, Is.False);
            Assert.That(Angle(h.Bones[LeftElbow].rotation, elbow), Is.LessThan(0.01));
            Assert.That(Distance(h.Bones[Head].position, head), Is.LessThan(1e-5));
        }

        [Test]
        public void TheStoredTPoseReachesTheBonesAndNeverAPropWithABonesName()
        {
            // The Avatar's stored T-pose is by name. A prop named like the left elbow sits first
            // in the hierarchy; the model stands with that elbow bent. Only the bone is posed.
            Vec3[] offsets = StubHumanoid.CanonicalOffsets();
            Humanoid h = StubHumanoid.Build(offsets);
            var skeleton = new List<SkeletonBone>();
            for (int j = 0; j < 24; j++)
                if (h.Bones[j] != null) skeleton.Add(new SkeletonBone { name = h.Bones[j].name, rotation = h.Rot[j], position = h.Pos[j] });
            h.Animator.avatar = new UnityEngine.Avatar { humanDescriptionForTests = new HumanDescription { skeleton = skeleton.ToArray() } };
            var prop = new GameObject(Protocol.HumanoidBones[LeftElbow]).transform;
            prop.SetParent(h.Root.transform);
            prop.SetAsFirstSibling();   // found before the bone by a search of the hierarchy by name
            Quaternion propRot = FipUnityMath.ToUnity(Quat.AxisAngle(new Vec3(0, 0, 1), 0.3));
            prop.localRotation = propRot;
            Quaternion bent = FipUnityMath.ToUnity(Quat.AxisAngle(new Vec3(0, 1, 0), 0.9)) * h.Rot[LeftElbow];
            h.Bones[LeftElbow].localRotation = bent;

            using (new AvatarTPose(h.Animator))
            {
                Assert.That(Angle(h.Bones[LeftElbow].localRotation, h.Rot[LeftElbow]), Is.LessThan(0.01), "the bone in its stored T-pose");
                Assert.That(Angle(prop.localRotation, propRot), Is.LessThan(0.01), "the prop untouched");
            }
            Assert.That(Angle(h.Bones[LeftElbow].localRotation, bent), Is.LessThan(0.01), "put back after the capture");

            // Driven by a performer in T-pose (identity rotations), the avatar stands in the
            // stored T-pose, not in the pose it was set up in.
            h.Avatar.restPose = RestPoseSource.AvatarTPose;
            h.Avatar.blendSeconds = 0f;
            Assert.That(h.Avatar.Setup(), Is.True);
            var d = new Driven(h, offsets);
            d.Buffer.Push(new FrameMessage { Performer = 0, Seq = 1, TimeUs = 1, Rotations = MsgPackTestsIdentity() }, FipClient.Now);
            Call(h.Avatar, "LateUpdate");
            Assert.That(Angle(h.Bones[LeftElbow].localRotation, h.Rot[LeftElbow]), Is.LessThan(0.01));
            Assert.That(Angle(prop.localRotation, propRot), Is.LessThan(0.01));
        }

        static Quat[] MsgPackTestsIdentity()
        {
            var q = new Quat[24];
            for (int j = 0; j < 24; j++) q[j] = Quat.Identity;
            return q;
        }

        static FrameMessage Walking(long seq)
        {
            var f = new FrameMessage { Performer = 0, Seq = seq, TimeUs = seq * 16667, Rotations = MsgPackTestsIdentity() };
            f.HasRootPosition = true;
            f.RootPosition = new Vec3(0.01 * seq, 0.95, 0);
            return f;
        }

        [TestCase(FipRootMotionTarget.Transform)]
        [TestCase(FipRootMotionTarget.CharacterController)]
        public void RootMotionMovesTheTransformOrTheCharacterControllerAndPoseUpdatedFollows(FipRootMotionTarget target)
        {
            Vec3[] offsets = StubHumanoid.CanonicalOffsets();
            Humanoid h = StubHumanoid.Build(offsets);
            // The model is a child of the player object, which carries the CharacterController.
            var player = new GameObject("Player");
            CharacterController cc = player.AddComponent<CharacterController>();
            h.Root.transform.SetParent(player.transform);
            h.Avatar.rootMotionTarget = target;
            h.Avatar.rootScale = 1f;
            h.Avatar.blendSeconds = 0f;
            int events = 0, unityEvents = 0;
            h.Avatar.PoseUpdated += a => events++;
            h.Avatar.onPoseUpdated.AddListener(() => unityEvents++);
            Assert.That(h.Avatar.Setup(), Is.True);
            var d = new Driven(h, offsets);
            for (long seq = 1; seq <= 21; seq++)
            {
                d.Buffer.Push(Walking(seq), FipClient.Now);
                Call(h.Avatar, "LateUpdate");
            }
            // 20 steps of 1 cm along x, on the avatar or on the player that carries the controller.
            Transform moved = target == FipRootMotionTarget.CharacterController ? player.transform : h.Root.transform;
            Assert.That(moved.position.x, Is.EqualTo(0.20f).Within(1e-4f));
            Assert.That(cc.movesForTests.Count, Is.EqualTo(target == FipRootMotionTarget.CharacterController ? 20 : 0));
            Assert.That(h.Bones[0].localPosition.x, Is.EqualTo(0f).Within(1e-4f), "the hips stay above the root");
            Assert.That(h.Bones[0].position.y - h.Root.transform.position.y, Is.EqualTo(0.95f).Within(1e-4f));
            Assert.That(events, Is.EqualTo(21));
            Assert.That(unityEvents, Is.EqualTo(21));
            Thread.Sleep(300);
            for (int i = 0; i < 5; i++) Call(h.Avatar, "LateUpdate");   // stale, blended out at once: nothing written
            Assert.That(events, Is.EqualTo(21), "no event while the Animator's pose stands");
        }

        [Test]
        public void OnDisablePutsBackWhatTheAvatarMoved()
        {
            Vec3[] offsets = StubHumanoid.CanonicalOffsets();
            Humanoid h = StubHumanoid.Build(offsets);
            Assert.That(h.Avatar.Setup(), Is.True);
            var d = new Driven(h, offsets);
            d.Frames(30, true);
            Assert.That(Distance(h.Bones[Head].localPosition, h.Pos[Head]), Is.GreaterThan(0.01));
            Assert.That(h.Avatar.Setup(), Is.True, "set up again while driven");
            d.Frames(5, true);
            Call(h.Avatar, "OnDisable");
            AtRecordedPose(h, "after OnDisable (the snapshot is still the avatar's own pose)");
            Assert.That(h.Avatar.Weight, Is.EqualTo(0f));
            // Enabled again: the stream blends in from here rather than popping.
            Call(h.Avatar, "OnEnable");
            h.Avatar.blendSeconds = 0.5f;
            d.Frames(1, true);
            Assert.That(h.Avatar.Weight, Is.EqualTo(1f / 30).Within(1e-4));
        }
    }
}
