"""Foundation shared by both stages: the model constants, anthropometry, trials and the skeletal dynamics."""
