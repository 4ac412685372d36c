# One visual latent Z_t of the policy at one control step: L tokens of D dims, row-major float32.
# header.stamp identifies the step: the ExecutedAction of the same step carries the same stamp.

std_msgs/Header header

# L, the number of latent tokens.
uint32 tokens
# D, the dimension of each token.
uint32 dim
# Z_t, tokens * dim values, row-major (token after token).
float32[] data
