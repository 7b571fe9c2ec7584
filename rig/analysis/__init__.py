"""Pure functions of measurements and models: sampled-loop predictions, tone fits, S_o estimation."""
