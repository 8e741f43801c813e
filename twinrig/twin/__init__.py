"""The twin from data: an excitation that determines the rig's parameters
(`excitation`), recordings of it read through the signal map (`recording`),
the physics plant fitted to them (`fit`) and its report (`report`)."""
