// ShapeSense patch firmware as an Arduino sketch folder: open this folder in the Arduino IDE (board:
// Arduino Uno or Nano, ATmega328P) and upload. The IDE builds this file and everything under src/;
// setup() and loop() are in src/app.cpp. `make -C firmware sketch` builds it the same way, from the
// Arduino core's own platform.txt recipes (tools/arduino_sketch.py). See README.md in this folder.
