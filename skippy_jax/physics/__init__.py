"""Physics shared by both machine families: DC motors and the velocity servo (Sec. 4.4.4), the
regressive leaf springs (Sec. 7.1, Table 7.2), the balance quantities of eqs. 4.3-4.22 and
6.13-6.28 (H_G, Y1, Y2, D, Gv, Tc, gains) and the MJX-tree helpers they are computed with."""
