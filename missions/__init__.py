"""What to fly: the paper's reference trajectories and the example scripts that fly them."""
