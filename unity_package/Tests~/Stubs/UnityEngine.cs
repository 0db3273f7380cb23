// Minimal hand-written stand-ins for the UnityEngine members this package uses, so
// Runtime/Unity and the sample compile here without Unity (CI: .ci/unity-tests.sh). Only
// signatures matter; little here runs (Debug records what is logged, for the Unity-layer
// tests in Tests~/Unity). Keep it to what the package calls.
// Compiled a second time with UNITY_2023_1_OR_NEWER (Unity 6's API), where FindObjectOfType
// is an obsolete error as there, so any use of it breaks the build; and with UNITY_WEBGL.
using System;

namespace UnityEngine
{
    public class Object
    {
        public string name { get; set; }
#if UNITY_2023_1_OR_NEWER
        [Obsolete("Object.FindObjectOfType has been deprecated. Use Object.FindFirstObjectByType instead or if finding any instance is acceptable the faster Object.FindAnyObjectByType", true)]
#endif
        public static T FindObjectOfType<T>() where T : Object { return null; }
        public static T FindFirstObjectByType<T>() where T : Object { return null; }
    }

    public class Component : Object
    {
        public Transform transform { get { return null; } }
        public GameObject gameObject { get { return null; } }
        public T GetComponent<T>() { return default(T); }
        public T[] GetComponentsInChildren<T>(bool includeInactive) { return new T[0]; }
    }

    public class Behaviour : Component { public bool enabled { get; set; } }
    public class MonoBehaviour : Behaviour { }
    public class ScriptableObject : Object { }

    public sealed class GameObject : Object
    {
        public GameObject(string name) { this.name = name; }
        public Transform transform { get { return null; } }
        public T AddComponent<T>() where T : Component { return null; }
        public T GetComponent<T>() { return default(T); }
        public void SetActive(bool value) { }
    }

    public class Transform : Component
    {
        public Vector3 position { get; set; }
        public Vector3 localPosition { get; set; }
        public Quaternion rotation { get; set; }
        public Quaternion localRotation { get; set; }
    }

    public class Animator : Behaviour
    {
        public bool isHuman { get { return false; } }
        public Avatar avatar { get; set; }
        public Transform GetBoneTransform(HumanBodyBones humanBoneId) { return null; }
    }

    public class Avatar : Object
    {
        public HumanDescription humanDescription { get { return default(HumanDescription); } }
    }

    public struct HumanDescription { public SkeletonBone[] skeleton; }

    public struct SkeletonBone
    {
        public string name;
        public Vector3 position;
        public Quaternion rotation;
    }

    // Values as in Unity (UpperChest was added last).
    public enum HumanBodyBones
    {
        Hips = 0, LeftUpperLeg = 1, RightUpperLeg = 2, LeftLowerLeg = 3, RightLowerLeg = 4,
        LeftFoot = 5, RightFoot = 6, Spine = 7, Chest = 8, Neck = 9, Head = 10, LeftShoulder = 11,
        RightShoulder = 12, LeftUpperArm = 13, RightUpperArm = 14, LeftLowerArm = 15,
        RightLowerArm = 16, LeftHand = 17, RightHand = 18, LeftToes = 19, RightToes = 20,
        UpperChest = 54,
    }

    public struct Vector3
    {
        public float x, y, z;
        public Vector3(float x, float y, float z) { this.x = x; this.y = y; this.z = z; }
    }

    public struct Quaternion
    {
        public float x, y, z, w;
        public Quaternion(float x, float y, float z, float w) { this.x = x; this.y = y; this.z = z; this.w = w; }
    }

    public struct Rect
    {
        public Rect(float x, float y, float width, float height) { }
    }

    public static class Time
    {
        /// <summary>Not Unity API: the frame's real step, set by tests; deltaTime is it times
        /// timeScale, as in Unity.</summary>
        public static float unscaledDeltaTimeForTests;
        public static float timeScale { get; set; }
        static Time() { timeScale = 1f; }
        public static float deltaTime { get { return unscaledDeltaTimeForTests * timeScale; } }
        public static float unscaledDeltaTime { get { return unscaledDeltaTimeForTests; } }
    }
    public static class Application { public static bool isPlaying { get { return false; } } }

    public static class Debug
    {
        /// <summary>Not Unity API: what was logged ("Log: ...", "Warning: ...", "Error: ..."),
        /// so the Unity-layer tests can check the package's messages.</summary>
        public static readonly System.Collections.Generic.List<string> Logged = new System.Collections.Generic.List<string>();
        static void Add(string kind, object message) { lock (Logged) Logged.Add(kind + ": " + message); }
        public static void Log(object message, Object context) { Add("Log", message); }
        public static void LogWarning(object message, Object context) { Add("Warning", message); }
        public static void LogError(object message, Object context) { Add("Error", message); }
    }

    public class GUIStyle { }
    public class GUISkin { public GUIStyle box { get { return null; } } }
    public sealed class GUILayoutOption { }
    public class GUI { public static GUISkin skin { get { return null; } } }

    public class GUILayout
    {
        public static void BeginArea(Rect screenRect, GUIStyle style) { }
        public static void EndArea() { }
        public static void Label(string text, params GUILayoutOption[] options) { }
        public static bool Button(string text, params GUILayoutOption[] options) { return false; }
        public static void BeginHorizontal(params GUILayoutOption[] options) { }
        public static void EndHorizontal() { }
    }

    [AttributeUsage(AttributeTargets.Field)]
    public class PropertyAttribute : Attribute { }

    public sealed class TooltipAttribute : PropertyAttribute { public TooltipAttribute(string tooltip) { } }
    public sealed class RangeAttribute : PropertyAttribute { public RangeAttribute(float min, float max) { } }

    [AttributeUsage(AttributeTargets.Class)]
    public sealed class AddComponentMenu : Attribute { public AddComponentMenu(string menuName) { } }

    [AttributeUsage(AttributeTargets.Class)]
    public sealed class DisallowMultipleComponent : Attribute { }

    [AttributeUsage(AttributeTargets.Class)]
    public sealed class DefaultExecutionOrder : Attribute
    {
        public DefaultExecutionOrder(int order) { this.order = order; }
        public int order { get; private set; }
    }

    [AttributeUsage(AttributeTargets.Class, AllowMultiple = true)]
    public sealed class RequireComponent : Attribute { public RequireComponent(Type requiredComponent) { } }
}
