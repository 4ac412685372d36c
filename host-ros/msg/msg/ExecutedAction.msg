# The action a_t the robot executed at one control step (A values).
# header.stamp must equal the stamp of the LatentFrame Z_t of the same step.

std_msgs/Header header

# a_t, the A values of the executed action.
float32[] data
