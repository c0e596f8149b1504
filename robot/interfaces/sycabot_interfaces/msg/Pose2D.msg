# a planar pose: metres and radians (the MPC path points)
float64 x
float64 y
float64 theta
