"""The IMU layer: six virtual sensors synthesised from motion (``synthesis``), a seeded
model of real-sensor errors (``corruption``) and FIP's root-relative input normalisation
(``normalization``). Training data, evaluation data and the server's replay source all go
through these same functions. Torch, float32, model frame (Y up, metres, m/s^2).
"""
