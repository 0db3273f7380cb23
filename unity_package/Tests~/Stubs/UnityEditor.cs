// Minimal stand-ins for the UnityEditor members the package's Editor folder uses; see
// UnityEngine.cs. Signatures only.
using System;
using UnityEngine;

namespace UnityEditor
{
    public class Editor : ScriptableObject
    {
        public UnityEngine.Object target { get { return null; } }
        public SerializedObject serializedObject { get { return null; } }
        public virtual void OnInspectorGUI() { }
        public virtual bool RequiresConstantRepaint() { return false; }
        public bool DrawDefaultInspector() { return false; }
    }

    [AttributeUsage(AttributeTargets.Class)]
    public sealed class CustomEditor : Attribute { public CustomEditor(Type inspectedType) { } }

    [AttributeUsage(AttributeTargets.Method, AllowMultiple = true)]
    public sealed class MenuItem : Attribute
    {
        public MenuItem(string itemName) { }
        public MenuItem(string itemName, bool isValidateFunction) { }
        public MenuItem(string itemName, bool isValidateFunction, int priority) { }
    }

    public class SerializedObject
    {
        public void Update() { }
        public bool ApplyModifiedProperties() { return false; }
        public SerializedProperty GetIterator() { return null; }
        public SerializedProperty FindProperty(string propertyPath) { return null; }
    }

    public class SerializedProperty
    {
        public string name { get { return ""; } }
        public int arraySize { get; set; }
        public bool boolValue { get; set; }
        public bool NextVisible(bool enterChildren) { return false; }
        public SerializedProperty GetArrayElementAtIndex(int index) { return null; }
    }

    public enum MessageType { None, Info, Warning, Error }

    public sealed class EditorStyles { public static GUIStyle boldLabel { get { return null; } } }

    public sealed class EditorGUILayout
    {
        public static void Space() { }
        public static void LabelField(string label, string label2, params GUILayoutOption[] options) { }
        public static void LabelField(string label, GUIStyle style, params GUILayoutOption[] options) { }
        public static void HelpBox(string message, MessageType type) { }
        public static Rect BeginHorizontal(params GUILayoutOption[] options) { return default(Rect); }
        public static void EndHorizontal() { }
        public static bool PropertyField(SerializedProperty property, bool includeChildren, params GUILayoutOption[] options) { return false; }
        public static bool Foldout(bool foldout, string content) { return foldout; }
        public static bool Toggle(string label, bool value, params GUILayoutOption[] options) { return value; }
        public static int Popup(string label, int selectedIndex, string[] displayedOptions, params GUILayoutOption[] options) { return selectedIndex; }
    }

    public static class Selection { public static GameObject activeGameObject { get { return null; } } }

    public static class Undo
    {
        public static T AddComponent<T>(GameObject gameObject) where T : Component { return null; }
        public static void RegisterCreatedObjectUndo(UnityEngine.Object objectToUndo, string name) { }
        public static void RecordObject(UnityEngine.Object objectToUndo, string name) { }
    }

    public static class EditorUtility
    {
        public static bool DisplayDialog(string title, string message, string ok) { return false; }
    }
}
