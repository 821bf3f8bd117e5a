"""Where scenes come from: file formats (files: the Suction FCN layout, GraspNet-style PNGs, the
project's .npz), folders of scenes (folder), and source strings, builtin:NAME and
generated:SET[:SEED] included, and uploads (resolve)."""
