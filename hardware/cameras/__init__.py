"""Cameras: the interface every camera meets (camera.py), the OpenCV driver for V4L2
devices, files and streams, a folder of images, and the fake with fault injection."""
