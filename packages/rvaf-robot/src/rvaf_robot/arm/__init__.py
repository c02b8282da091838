"""Arms behind the bridge: the abstract ``Arm``, the arm node (``ArmServer`` over an
``ArmBackend``) and its Zenoh client (``ZenohArm``)."""
