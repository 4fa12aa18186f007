"""The photometric room: inverse-rendering calibration from the images themselves.

- :mod:`.texture`: a target's cells under a separable Gaussian blur, with derivatives;
- :mod:`.image_model`: what a calibration predicts at each pixel (board point under the pixel, blur,
  gain, offset, vignetting, gamma) and the Jacobians;
- :mod:`.fit`: the coarse-to-fine robust Levenberg-Marquardt over intrinsics, poses and nuisances.

The method family that uses them is :mod:`omnibench.methods.photometric`.
"""
