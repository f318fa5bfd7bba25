"""Human3.6M-format IO, keypoint readers, synthetic motion, windowing."""
