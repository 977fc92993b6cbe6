"""The double-pendulum family (Chs. 4-6): reaction-wheel pendulum, inverted double pendulum,
rolling double pendulum, stick on a wheel, slopes. Model (MJCF), controller model, plants,
control laws (general, rolling, slope, RWP) and the closed loop."""
