"""taichi-thorax: supine chest breathing, open and fast.

Layers, one way: geometry -> model -> solver -> studies -> io/render. `ti.init` is never called
at import; entry points (the CLI, the tests' fixture) call `taichi_thorax.solver.init_taichi`.
"""
__version__ = "0.1.0"
