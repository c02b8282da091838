"""Recording demonstrations from the bridge: frames and states at their own rates, aligned by
time, labelled with the same keyframe rule as the simulator, written in the same dataset format."""
