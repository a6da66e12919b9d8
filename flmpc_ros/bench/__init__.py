"""flmpc-bench: controller speed and quality in process, the nodes over DDS, the soak."""
