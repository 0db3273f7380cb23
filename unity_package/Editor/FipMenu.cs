// GameObject > FIP Bridge > Drive Selected Humanoid: the two-click set-up. Adds a
// FipConnection to the scene if there is none and a FipAvatar to the selected model.
using UnityEditor;
using UnityEngine;

namespace FipBridge.Unity.Editor
{
    public static class FipMenu
    {
        const string Item = "GameObject/FIP Bridge/Drive Selected Humanoid";

        [MenuItem(Item, true)]
        static bool CanDrive()
        {
            GameObject go = Selection.activeGameObject;
            return go != null && go.GetComponent<Animator>() != null;
        }

        [MenuItem(Item, false, 10)]
        static void Drive()
        {
            GameObject go = Selection.activeGameObject;
            var animator = go.GetComponent<Animator>();
            if (!animator.isHuman)
            {
                EditorUtility.DisplayDialog("FIP Bridge", go.name + " is not a Humanoid: set its Rig > Animation Type to Humanoid.", "OK");
                return;
            }
            if (FipUnityCompat.FindFirst<FipConnection>() == null)
            {
                var c = new GameObject("FIP Connection");
                c.AddComponent<FipConnection>();
                Undo.RegisterCreatedObjectUndo(c, "Add FIP Connection");
            }
            if (go.GetComponent<FipAvatar>() == null) Undo.AddComponent<FipAvatar>(go);
        }
    }
}
