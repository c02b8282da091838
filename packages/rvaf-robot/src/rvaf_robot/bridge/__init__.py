"""The Zenoh bridge: key expressions, typed messages over the rvaf_core wire codec, sessions,
heartbeats, the camera observer and the policy service."""
