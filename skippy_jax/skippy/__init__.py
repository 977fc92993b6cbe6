"""Skippy in 2D (Ch. 7, App. B): kinematics (hopper6gq), tree and controller model, the MJX
plant with closed loops and springs, the ideal plant, the balance controller and the hop."""
