// Network Pose sample, the Netcode for GameObjects half: put it with a FipNetworkPose and a
// FipAvatar on the player prefab (a NetworkObject). The owner sends its pose (it has the mocap
// link: FipConnection in its scene), the server relays it unreliably to every client, and the
// other copies of the player drive their avatars from it. Compiled only when the project has
// com.unity.netcode.gameobjects (FIP_NETCODE, the asmdef's version define), so the sample
// imports without it. An RPC's byte[] costs a copy and its serialisation per pose (128 B, 30
// times a second): fine for a sample; a game counting garbage would send with
// NetworkManager.CustomMessagingManager and a FastBufferWriter instead.
#if FIP_NETCODE
using Unity.Netcode;
using UnityEngine;

namespace FipBridge.Unity.Samples
{
    [AddComponentMenu("FIP Bridge/Samples/FIP Netcode Pose")]
    [RequireComponent(typeof(FipNetworkPose))]
    public class FipNetcodePose : NetworkBehaviour, IPoseTransport
    {
        FipNetworkPose _pose;

        public override void OnNetworkSpawn()
        {
            _pose = GetComponent<FipNetworkPose>();
            _pose.isLocalMocapPlayer = IsOwner;
            _pose.SetTransport(this);
        }

        public void Send(byte[] data, int offset, int count)
        {
            if (!IsSpawned) return;
            var copy = new byte[count];
            System.Array.Copy(data, offset, copy, 0, count);
            if (IsServer) PoseClientRpc(copy);   // a host with the mocap link
            else PoseServerRpc(copy);
        }

        [ServerRpc(Delivery = RpcDelivery.Unreliable)]
        void PoseServerRpc(byte[] data) { PoseClientRpc(data); }

        [ClientRpc(Delivery = RpcDelivery.Unreliable)]
        void PoseClientRpc(byte[] data)
        {
            if (IsOwner) return;   // our own pose, back from the server
            _pose.OnPoseMessage(data, 0, data.Length);
        }
    }
}
#endif
