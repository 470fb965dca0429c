# Gaussian state estimate.

std_msgs/Header header  # stamp = time of the estimate
float64[] mean          # state mean (length n)
float64[] covariance    # empty, or the n x n covariance in row-major order
