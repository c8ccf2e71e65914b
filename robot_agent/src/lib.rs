//! The robot side of osvp (kinematics, IK, collision model, motion, agent). Not built yet: the
//! crate exists so the workspace layout is complete.
