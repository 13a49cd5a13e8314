"""GPU renderer (DESIGN §8, GPU part): moderngl, EGL headless or a window."""
