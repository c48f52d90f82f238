"""One module per report kind: ``write(info, frames, poses, dets, pts, out) -> README text``."""
