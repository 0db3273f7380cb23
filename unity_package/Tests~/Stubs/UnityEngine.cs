// Minimal hand-written stand-ins for the UnityEngine members this package uses, so
// Runtime/Unity and the sample compile here without Unity (CI: .ci/unity-tests.sh). Only
// signatures matter, except what the Unity-layer tests (Tests~/Unity) run: Debug records what
// is logged, GameObject/AddComponent/GetComponent, a Transform hierarchy with Unity's world =
// parent * local, and a Humanoid Animator over it. Keep it to what the package calls.
// Compiled a second time with UNITY_2023_1_OR_NEWER (Unity 6's API), where FindObjectOfType
// is an obsolete error as there, so any use of it breaks the build; and with UNITY_WEBGL.
using System;

namespace UnityEngine.Events
{
    public class UnityEvent
    {
        readonly System.Collections.Generic.List<UnityEngine.Events.UnityAction> _listeners = new System.Collections.Generic.List<UnityAction>();
        public void AddListener(UnityAction call) { _listeners.Add(call); }
        public void RemoveListener(UnityAction call) { _listeners.Remove(call); }
        public void Invoke() { for (int i = 0; i < _listeners.Count; i++) _listeners[i](); }
    }

    public delegate void UnityAction();
}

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
        public static void Destroy(Object obj) { }
    }

    /// <summary>Components live on a GameObject (as in Unity) when made by AddComponent; one
    /// made with new (older tests) has none: transform null, GetComponent default.</summary>
    public class Component : Object
    {
        internal GameObject _gameObject;
        public Transform transform { get { return _gameObject != null ? _gameObject.transform : this as Transform; } }
        public GameObject gameObject { get { return _gameObject; } }
        public T GetComponent<T>() { return _gameObject == null ? default(T) : _gameObject.GetComponent<T>(); }
        public T GetComponentInParent<T>()
        {
            for (Transform t = transform; t != null; t = t.parent)
            {
                T c = t.GetComponent<T>();
                if (c != null) return c;
            }
            return default(T);
        }
        public T[] GetComponentsInChildren<T>(bool includeInactive)
        {
            var found = new System.Collections.Generic.List<T>();
            if (transform != null) transform.Collect(found);
            return found.ToArray();
        }
    }

    public class Behaviour : Component
    {
        bool _enabled = true;
        public bool enabled { get { return _enabled; } set { _enabled = value; } }
    }
    public class MonoBehaviour : Behaviour { }
    public class ScriptableObject : Object { }

    public sealed class GameObject : Object
    {
        readonly System.Collections.Generic.List<Component> _components = new System.Collections.Generic.List<Component>();
        readonly Transform _transform;
        public GameObject(string name)
        {
            this.name = name;
            _transform = new Transform();
            _transform._gameObject = this;
            _transform.name = name;
            _components.Add(_transform);
        }
        public Transform transform { get { return _transform; } }
        /// <summary>As Unity, minus the messages (tests call Awake/OnEnable by reflection).</summary>
        public T AddComponent<T>() where T : Component
        {
            var c = (T)Activator.CreateInstance(typeof(T));
            c._gameObject = this;
            c.name = name;
            _components.Add(c);
            return c;
        }
        public T GetComponent<T>()
        {
            foreach (Component c in _components) if (c is T) return (T)(object)c;
            return default(T);
        }
        public void SetActive(bool value) { }
    }

    /// <summary>Local rotation and position under a parent, world = parent * local (no scale).</summary>
    public class Transform : Component
    {
        Transform _parent;
        readonly System.Collections.Generic.List<Transform> _children = new System.Collections.Generic.List<Transform>();
        public Vector3 localPosition { get; set; }
        public Quaternion localRotation { get; set; }
        public Transform() { localRotation = Quaternion.identity; }

        public Transform parent { get { return _parent; } set { SetParent(value); } }
        public int childCount { get { return _children.Count; } }
        public Transform GetChild(int index) { return _children[index]; }
        public void SetAsFirstSibling()
        {
            if (_parent == null) return;
            _parent._children.Remove(this);
            _parent._children.Insert(0, this);
        }

        public void SetParent(Transform p, bool worldPositionStays)
        {
            if (worldPositionStays) { SetParent(p); return; }
            if (_parent != null) _parent._children.Remove(this);
            _parent = p;
            if (p != null) p._children.Add(this);
        }

        /// <summary>Keeps the world pose, as Unity's default does.</summary>
        public void SetParent(Transform p)
        {
            Vector3 pos = position;
            Quaternion rot = rotation;
            if (_parent != null) _parent._children.Remove(this);
            _parent = p;
            if (p != null) p._children.Add(this);
            position = pos;
            rotation = rot;
        }

        public Vector3 position
        {
            get { return _parent == null ? localPosition : _parent.position + _parent.rotation * localPosition; }
            set { localPosition = _parent == null ? value : Quaternion.Inverse(_parent.rotation) * (value - _parent.position); }
        }

        public Quaternion rotation
        {
            get { return _parent == null ? localRotation : _parent.rotation * localRotation; }
            set { localRotation = _parent == null ? value : Quaternion.Inverse(_parent.rotation) * value; }
        }

        internal void Collect<T>(System.Collections.Generic.List<T> found)
        {
            object self = this;
            if (self is T) found.Add((T)self);
            foreach (Transform c in _children) c.Collect(found);
        }
    }

    public class RuntimeAnimatorController : Object { }

    public class Collider : Component { }

    public enum CollisionFlags { None = 0, Sides = 1, Above = 2, Below = 4 }

    /// <summary>Moves its transform by what Move is given (no collisions here) and records it.</summary>
    public class CharacterController : Collider
    {
        /// <summary>Not Unity API: each Move's motion, for the tests.</summary>
        public readonly System.Collections.Generic.List<Vector3> movesForTests = new System.Collections.Generic.List<Vector3>();
        public CollisionFlags Move(Vector3 motion)
        {
            movesForTests.Add(motion);
            transform.position = transform.position + motion;
            return CollisionFlags.None;
        }
    }

    /// <summary>A Humanoid once tests fill humanBonesForTests (not Unity API), as Unity's
    /// avatar maps HumanBodyBones to the rig's transforms.</summary>
    public class Animator : Behaviour
    {
        public readonly System.Collections.Generic.Dictionary<HumanBodyBones, Transform> humanBonesForTests =
            new System.Collections.Generic.Dictionary<HumanBodyBones, Transform>();
        public bool isHuman { get { return humanBonesForTests.Count > 0; } }
        public Avatar avatar { get; set; }
        public RuntimeAnimatorController runtimeAnimatorController { get; set; }
        public void Rebind() { }
        public Transform GetBoneTransform(HumanBodyBones humanBoneId)
        {
            Transform t;
            return humanBonesForTests.TryGetValue(humanBoneId, out t) ? t : null;
        }
    }

    public class Avatar : Object
    {
        public bool isValid { get { return true; } }
        public bool isHuman { get { return humanDescriptionForTests.human != null; } }
        /// <summary>Not Unity API: what humanDescription returns (the import's stored T-pose).</summary>
        public HumanDescription humanDescriptionForTests;
        public HumanDescription humanDescription { get { return humanDescriptionForTests; } }
    }

    public struct HumanDescription
    {
        public HumanBone[] human;
        public SkeletonBone[] skeleton;
        public float upperArmTwist, lowerArmTwist, upperLegTwist, lowerLegTwist, armStretch, legStretch, feetSpacing;
        public bool hasTranslationDoF;
    }

    public struct HumanBone
    {
        public string boneName;
        public string humanName;
        public HumanLimit limit;
    }

    public struct HumanLimit { public bool useDefaultValues; }

    public struct SkeletonBone
    {
        public string name;
        public Vector3 position;
        public Quaternion rotation;
        public Vector3 scale;
    }

    public static class AvatarBuilder
    {
        public static Avatar BuildHumanAvatar(GameObject go, HumanDescription humanDescription) { return new Avatar { humanDescriptionForTests = humanDescription }; }
    }

    public class WaitForSecondsRealtime
    {
        public WaitForSecondsRealtime(float time) { }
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
        public static Vector3 zero { get { return new Vector3(0, 0, 0); } }
        public static Vector3 one { get { return new Vector3(1, 1, 1); } }
        public static Vector3 operator +(Vector3 a, Vector3 b) { return new Vector3(a.x + b.x, a.y + b.y, a.z + b.z); }
        public static Vector3 operator -(Vector3 a, Vector3 b) { return new Vector3(a.x - b.x, a.y - b.y, a.z - b.z); }
    }

    public struct Quaternion
    {
        public float x, y, z, w;
        public Quaternion(float x, float y, float z, float w) { this.x = x; this.y = y; this.z = z; this.w = w; }
        public static Quaternion identity { get { return new Quaternion(0, 0, 0, 1); } }
        public static Quaternion Inverse(Quaternion q) { return new Quaternion(-q.x, -q.y, -q.z, q.w); }
        public static Quaternion operator *(Quaternion a, Quaternion b)
        {
            return new Quaternion(
                a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
                a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
                a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
                a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z);
        }
        public static Vector3 operator *(Quaternion q, Vector3 v)
        {
            // v + 2w(u x v) + 2 u x (u x v), u the vector part
            float cx = q.y * v.z - q.z * v.y, cy = q.z * v.x - q.x * v.z, cz = q.x * v.y - q.y * v.x;
            float ccx = q.y * cz - q.z * cy, ccy = q.z * cx - q.x * cz, ccz = q.x * cy - q.y * cx;
            return new Vector3(v.x + 2 * (q.w * cx + ccx), v.y + 2 * (q.w * cy + ccy), v.z + 2 * (q.w * cz + ccz));
        }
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
        public static float realtimeSinceStartup { get { return (float)System.Diagnostics.Stopwatch.GetTimestamp() / System.Diagnostics.Stopwatch.Frequency; } }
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

namespace UnityEngine.TestTools
{
    /// <summary>A coroutine test Unity's Test Runner steps through frames (compiled here, not run).</summary>
    [AttributeUsage(AttributeTargets.Method)]
    public sealed class UnityTestAttribute : Attribute { }
}
