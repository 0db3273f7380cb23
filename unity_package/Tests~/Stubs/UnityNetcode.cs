// A hand-written stand-in for the few Netcode for GameObjects 1.x members the Network Pose
// sample uses (FipNetcodePose), so CI compiles that half too (with FIP_NETCODE, as the
// sample's asmdef defines when com.unity.netcode.gameobjects is installed). Signatures as in
// Netcode 1.x; nothing here runs.
using System;
using UnityEngine;

namespace Unity.Netcode
{
    public enum RpcDelivery { Reliable = 0, Unreliable = 1 }

    public abstract class RpcAttribute : Attribute { public RpcDelivery Delivery = RpcDelivery.Reliable; }

    [AttributeUsage(AttributeTargets.Method)]
    public class ServerRpcAttribute : RpcAttribute { public bool RequireOwnership = true; }

    [AttributeUsage(AttributeTargets.Method)]
    public class ClientRpcAttribute : RpcAttribute { }

    public abstract class NetworkBehaviour : MonoBehaviour
    {
        public bool IsOwner { get { return false; } }
        public bool IsServer { get { return false; } }
        public bool IsClient { get { return false; } }
        public bool IsSpawned { get { return false; } }
        public virtual void OnNetworkSpawn() { }
        public virtual void OnNetworkDespawn() { }
    }
}
