"""md's core: the box, frames, the pair laws, the compiled kernels and the neighbour lists."""
