# A set of transforms (the /tf and /tf_static message).
geometry_msgs/TransformStamped[] transforms
