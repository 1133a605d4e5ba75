"""dpib_taichi: hybrid discrete-particle / immersed-boundary simulation of intruders in granular beds.

After Xu, Padding, van der Hoef and Kuipers, Chem. Eng. Sci. 2013. Python + Taichi;
the same code on CPU and GPU.
"""
__version__ = "0.1.2"
