# An Interrupt at step t: drop the rest of the action chunk and replan now, guided (Online Gradient
# Guidance) towards target. header.stamp and header.frame_id are those of the LatentFrame Z_t.

std_msgs/Header header

# The step index t of the Interrupt (as in StepReport.step).
uint64 step
# L, the number of latent tokens.
uint32 tokens
# D, the dimension of each token.
uint32 dim
# dZ_corr = dZ_exp - dZ_dev (tokens * dim values, row-major): the latent change that brings execution
# back on the predicted course; the guided replan steers M(Z_t, a_hat) towards it.
float32[] target
# Z_t, the latent the target refers to (tokens * dim values, row-major).
float32[] latent
