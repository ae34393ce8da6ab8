"""Side physics of the MD model: two-body restitution, the FCC trap energy."""
