"""pip_rover_control: True Digital Control for the pip-rover wheels.

``pip_rover_control.tdc`` (design) and ``pip_rover_control.ident``
(identification) are the numpy/scipy core; the node modules are thin rclpy
adapters over it.
"""
