"""Pure functions of measurements and models: sampled-loop predictions, S_o estimates, stability evidence, criteria."""
