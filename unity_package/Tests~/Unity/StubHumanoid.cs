// A stub Humanoid for the Unity-layer tests: GameObjects in a Transform hierarchy on the
// protocol's canonical skeleton, without Neck (the head is placed through a virtual joint) and
// the hand ends, an Animator whose humanoid map the test fills, a FipAvatar on the root.
using System;
using FipBridge.Unity;
using UnityEngine;

namespace FipBridge.Tests.UnityLayer
{
    public static class StubHumanoid
    {
        const int Neck = 12;

        public sealed class Humanoid
        {
            public GameObject Root;
            public Animator Animator;
            public FipAvatar Avatar;
            public Transform[] Bones = new Transform[24];
            public Quaternion[] Rot = new Quaternion[24];
            public Vector3[] Pos = new Vector3[24];
        }

        /// <summary>A rig on the protocol's canonical skeleton (Unity convention), without Neck
        /// and the hand ends, each bone under its nearest present ancestor.</summary>
        public static Humanoid Build(Vec3[] offsets)
        {
            var h = new Humanoid { Root = new GameObject("Avatar") };
            h.Animator = h.Root.AddComponent<Animator>();
            var world = new Vec3[24];
            for (int j = 0; j < 22; j++)
            {
                int p = Protocol.Parents[j];
                world[j] = p < 0 ? offsets[j] : world[p] + offsets[j];
                if (j == Neck) continue;
                int a = p;
                while (a >= 0 && h.Bones[a] == null) a = Protocol.Parents[a];
                var t = new GameObject(Protocol.HumanoidBones[j]).transform;
                t.SetParent(a < 0 ? h.Root.transform : h.Bones[a]);
                t.position = FipUnityMath.ToUnity(world[j]);
                h.Bones[j] = t;
                h.Animator.humanBonesForTests[(HumanBodyBones)Enum.Parse(typeof(HumanBodyBones), Protocol.HumanoidBones[j])] = t;
            }
            // A prop with a bone's name must never be taken for the bone (bones come from the Animator).
            new GameObject("Head").transform.SetParent(h.Root.transform);
            h.Avatar = h.Root.AddComponent<FipAvatar>();
            h.Avatar.restPose = RestPoseSource.CurrentPose;
            for (int j = 0; j < 24; j++)
                if (h.Bones[j] != null) { h.Rot[j] = h.Bones[j].localRotation; h.Pos[j] = h.Bones[j].localPosition; }
            return h;
        }

        /// <summary>The protocol's canonical skeleton (the hello vector's rest offsets, Unity convention).</summary>
        public static Vec3[] CanonicalOffsets()
        {
            var hello = (HelloMessage)ProtocolDecoder.Decode(System.IO.File.ReadAllBytes(System.IO.Path.Combine(VectorsDir(), "hello.msgpack")));
            return hello.RestOffsets;
        }

        static string VectorsDir()
        {
            string env = Environment.GetEnvironmentVariable("FIP_VECTORS");
            if (!string.IsNullOrEmpty(env)) return env;
            for (var d = new System.IO.DirectoryInfo(Environment.CurrentDirectory); d != null; d = d.Parent)
                if (System.IO.Directory.Exists(System.IO.Path.Combine(d.FullName, "protocol/vectors"))) return System.IO.Path.Combine(d.FullName, "protocol/vectors");
            throw new System.IO.DirectoryNotFoundException("protocol/vectors; set FIP_VECTORS");
        }
    }
}
