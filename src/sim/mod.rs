//! Simulation: grove generator, 2-D LiDAR and the robot's corridor-following navigation.
