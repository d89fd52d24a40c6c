"""The real firmware in the simavr AVR simulator: the C harness and HX711 model beside their Python driver."""
