"""Observers as real-time step objects behind one interface (``interface.Estimator``): the UIO of Eq. 3-5 with
constant, scheduled or Riccati gains, and an extended Kalman filter."""
