"""Pure camera maths, no Scene and no config: back-projection, projection and image normals
(camera, with its compiled loops in camera_loops), the validation of a capture's arrays
(validation) and the seal maths of the lip model (seal)."""
