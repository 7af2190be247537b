"""The pure core of tactool: the gate, contact phases, sync, kinematics, roles and the Episode; no I/O."""
