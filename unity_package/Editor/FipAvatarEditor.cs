// Inspector for FipAvatar: the usual fields, the bone mask labelled with joint and bone
// names, while playing the performer chosen from the server's list, whether frames arrive
// and the blend weight, and buttons for this avatar's performer.
using UnityEditor;
using UnityEngine;

namespace FipBridge.Unity.Editor
{
    [CustomEditor(typeof(FipAvatar))]
    public class FipAvatarEditor : UnityEditor.Editor
    {
        bool _showMask;

        public override bool RequiresConstantRepaint() { return Application.isPlaying; }

        public override void OnInspectorGUI()
        {
            serializedObject.Update();
            SerializedProperty p = serializedObject.GetIterator();
            p.NextVisible(true);   // m_Script
            while (p.NextVisible(false))
                if (p.name != "boneMask") EditorGUILayout.PropertyField(p, true);
            MaskGUI(serializedObject.FindProperty("boneMask"));
            serializedObject.ApplyModifiedProperties();

            var a = (FipAvatar)target;
            if (!Application.isPlaying) return;
            PerformerPopup(a);
            EditorGUILayout.Space();
            EditorGUILayout.LabelField("Receiving", a.Receiving ? "yes, seq " + a.LastSeq + FlagText(a.LastFlags) : "no (" + a.whenStale + ")");
            EditorGUILayout.LabelField("Weight", a.Weight.ToString("F2") + (a.Weight > 0 && a.Weight < 1 ? " (blending)" : ""));
            if (!string.IsNullOrEmpty(a.BonesSummary)) EditorGUILayout.LabelField("Rig", a.BonesSummary);
            EditorGUILayout.BeginHorizontal();
            if (GUILayout.Button("Calibrate")) a.Calibrate();
            if (GUILayout.Button("Yaw reset")) a.YawReset();
            if (GUILayout.Button("Capture rest pose")) a.CaptureRestPose();
            EditorGUILayout.EndHorizontal();
        }

        /// <summary>While playing: the performer chosen from the server's list ("3: Alice"),
        /// as the ids need not be 0, 1, 2; the Performer Id field above stays for edit mode.</summary>
        static void PerformerPopup(FipAvatar a)
        {
            FipConnection c = a.Connection;
            FipSession s = c == null ? null : c.Session;
            int n = s == null ? 0 : s.PerformerCount;
            if (n == 0) return;
            var labels = new string[n];
            int at = -1;
            for (int i = 0; i < n; i++)
            {
                int id = s.PerformerIdAt(i);
                PerformerInfo p = s.Performer(id);
                labels[i] = id + ": " + (p == null || string.IsNullOrEmpty(p.Name) ? "performer " + id : p.Name);
                if (id == a.performerId) at = i;
            }
            int chosen = EditorGUILayout.Popup("Performer", at, labels);
            if (chosen == at || chosen < 0) return;
            Undo.RecordObject(a, "Choose performer");
            a.performerId = s.PerformerIdAt(chosen);
        }

        void MaskGUI(SerializedProperty mask)
        {
            if (mask == null) return;
            if (mask.arraySize != Protocol.NumJoints) mask.arraySize = Protocol.NumJoints;
            _showMask = EditorGUILayout.Foldout(_showMask, "Bone mask");
            if (!_showMask) return;
            for (int j = 0; j < Protocol.NumJoints; j++)
            {
                string bone = Protocol.HumanoidBones[j] ?? "(no bone)";
                SerializedProperty e = mask.GetArrayElementAtIndex(j);
                e.boolValue = EditorGUILayout.Toggle(Protocol.JointNames[j] + "  ->  " + bone, e.boolValue);
            }
        }

        static string FlagText(int flags)
        {
            string s = "";
            if ((flags & Protocol.FlagDegraded) != 0) s += ", degraded";
            if ((flags & Protocol.FlagCalibrating) != 0) s += ", calibrating";
            if ((flags & Protocol.FlagNotCalibrated) != 0) s += ", not calibrated";
            return s;
        }
    }
}
