# Starts a new episode: the monitor forgets its lag buffer, its predictions and its detector state
# (the next step is step 0 again, in warm-up).
# header.stamp is the first stamp of the new episode: inputs still waiting with older stamps are
# dropped, and inputs that come later with older stamps are late. Stamps may restart (a simulator
# whose clock starts again at 0): only the new episode's own order counts after a reset.
# header.frame_id may name the episode; it is logged.

std_msgs/Header header
