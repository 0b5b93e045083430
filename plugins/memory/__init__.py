"""Short-term spatial memory: who is around the robot, where (robot-centric), and in which conversational role."""
