"""The standard rig's message model, shared by the synthetic generator and the recorder: its topics and
device constants, one Record per message (`records`), and Records as ROS messages (`ros`)."""
