# wheel commands of the Jetbot motor node (/SycaBot_W{id}/cmd_vel): right and left wheel inputs
float64 right
float64 left
