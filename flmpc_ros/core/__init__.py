"""The control core: model, feedback linearization, prediction and controllers; no ROS."""
