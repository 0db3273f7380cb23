// Play Mode tests for a project that opens this package in Unity (add
// "testables": ["com.fipbridge.unity"] to Packages/manifest.json, then Window > General > Test
// Runner > PlayMode). What CI without Unity cannot run: a real Humanoid (AvatarBuilder over a
// built hierarchy), Unity calling Start and LateUpdate in its own order, real Transforms. A
// stream through FipAvatar.SetSource bends the left elbow; when it stops the avatar blends
// back to its pose; disabling puts every bone back. CI compiles this file against its stubs
// (.ci/unity-tests.sh); it has not been run in Unity by the package's CI.
using System.Collections;
using System.Collections.Generic;
using NUnit.Framework;
using UnityEngine;
using UnityEngine.TestTools;

namespace FipBridge.Unity.Tests
{
    public class FipAvatarPlayModeTests
    {
        // A T-pose (Unity convention: +X the avatar's right), offsets from the parent, metres.
        static readonly float[,] Offsets = {
            { 0, 0.91f, 0 }, { -0.11f, -0.015f, -0.01f }, { 0.11f, -0.015f, -0.01f }, { 0, 0.08f, -0.04f },
            { 0, -0.38f, 0 }, { 0, -0.38f, 0 }, { 0, 0.07f, 0.015f }, { 0, -0.44f, 0 }, { 0, -0.44f, 0 },
            { 0, 0.2f, -0.01f }, { -0.01f, -0.05f, 0.14f }, { 0.01f, -0.05f, 0.14f }, { 0, 0.19f, -0.03f },
            { -0.07f, 0.11f, -0.02f }, { 0.07f, 0.11f, -0.02f }, { 0, 0.09f, 0.05f }, { -0.11f, 0.03f, -0.01f },
            { 0.11f, 0.03f, -0.01f }, { -0.26f, 0, 0 }, { 0.26f, 0, 0 }, { -0.25f, 0, 0 }, { 0.25f, 0, 0 },
        };
        const int LeftElbow = 18;

        readonly List<GameObject> _made = new List<GameObject>();

        [TearDown]
        public void TearDown()
        {
            foreach (GameObject g in _made) Object.Destroy(g);
            _made.Clear();
        }

        /// <summary>A Humanoid built at run time: 22 bones, an Avatar from AvatarBuilder.</summary>
        FipAvatar Build(out Transform[] bones)
        {
            var root = new GameObject("FIP test avatar");
            _made.Add(root);
            bones = new Transform[24];
            var human = new List<HumanBone>();
            var skeleton = new List<SkeletonBone> { new SkeletonBone { name = root.name, position = Vector3.zero, rotation = Quaternion.identity, scale = Vector3.one } };
            for (int j = 0; j < 22; j++)
            {
                var t = new GameObject(Protocol.HumanoidBones[j]).transform;
                t.SetParent(Protocol.Parents[j] < 0 ? root.transform : bones[Protocol.Parents[j]], false);
                t.localPosition = new Vector3(Offsets[j, 0], Offsets[j, 1], Offsets[j, 2]);
                bones[j] = t;
                human.Add(new HumanBone { humanName = Protocol.HumanoidBones[j], boneName = t.name, limit = new HumanLimit { useDefaultValues = true } });
                skeleton.Add(new SkeletonBone { name = t.name, position = t.localPosition, rotation = t.localRotation, scale = Vector3.one });
            }
            var description = new HumanDescription
            {
                human = human.ToArray(), skeleton = skeleton.ToArray(),
                upperArmTwist = 0.5f, lowerArmTwist = 0.5f, upperLegTwist = 0.5f, lowerLegTwist = 0.5f,
                armStretch = 0.05f, legStretch = 0.05f, feetSpacing = 0f, hasTranslationDoF = false,
            };
            Avatar avatar = AvatarBuilder.BuildHumanAvatar(root, description);
            Assert.That(avatar.isValid && avatar.isHuman, Is.True, "AvatarBuilder made no Humanoid");
            var animator = root.AddComponent<Animator>();
            animator.avatar = avatar;
            animator.Rebind();   // bind the new Avatar to the hierarchy now
            var a = root.AddComponent<FipAvatar>();
            a.restPose = RestPoseSource.AvatarTPose;
            a.blendSeconds = 0.1f;
            return a;
        }

        static FrameMessage Bent(long seq)
        {
            var f = new FrameMessage { Performer = 0, Seq = seq, TimeUs = seq * 16667, Rotations = new Quat[24] };
            for (int j = 0; j < 24; j++) f.Rotations[j] = Quat.Identity;
            f.Rotations[LeftElbow] = Quat.AxisAngle(new Vec3(0, 1, 0), 1.5);   // 86 degrees
            return f;
        }

        static float Degrees(Quaternion a, Quaternion b)
        {
            return (float)(Quat.Angle(FipUnityMath.ToCore(a), FipUnityMath.ToCore(b)) * 180 / System.Math.PI);
        }

        [UnityTest]
        public IEnumerator AStreamDrivesTheBonesStaleFramesBlendBackAndDisableRestores()
        {
            Transform[] bones;
            FipAvatar avatar = Build(out bones);
            var buffer = new PerformerBuffer(0, 0);
            avatar.SetSource(buffer, null);
            Quaternion rest = bones[LeftElbow].rotation;
            yield return null;   // Start: Setup through the Animator's humanoid map
            StringAssert.StartsWith("22 of 22 bones", avatar.BonesSummary);

            long seq = 0;
            for (float until = Time.realtimeSinceStartup + 0.4f; Time.realtimeSinceStartup < until;)
            {
                buffer.Push(Bent(++seq), FipClient.Now);   // by real time: a batch-mode player may run at 1000 fps
                yield return null;   // Unity runs LateUpdate
            }
            Assert.That(avatar.Receiving, Is.True);
            Assert.That(avatar.Weight, Is.EqualTo(1f));
            Assert.That(Degrees(bones[LeftElbow].rotation, rest), Is.EqualTo(86f).Within(1f), "the elbow follows the stream");

            yield return new WaitForSecondsRealtime(0.6f);   // stale after 0.25 s, blended back in 0.1 s
            Assert.That(avatar.Receiving, Is.False);
            Assert.That(avatar.Weight, Is.EqualTo(0f));
            Assert.That(Degrees(bones[LeftElbow].rotation, rest), Is.LessThan(0.1f), "back to the avatar's pose");

            for (float until = Time.realtimeSinceStartup + 0.2f; Time.realtimeSinceStartup < until;)
            {
                buffer.Push(Bent(++seq), FipClient.Now);
                yield return null;
            }
            Assert.That(Degrees(bones[LeftElbow].rotation, rest), Is.GreaterThan(10f));
            avatar.enabled = false;   // OnDisable
            Assert.That(Degrees(bones[LeftElbow].rotation, rest), Is.LessThan(0.1f), "OnDisable put the bone back");
        }
    }
}
