// Pin assignment of the ShapeSense board (ATmega328P, Arduino Uno/Nano, 16 MHz). See firmware/README.md.
#pragma once
#include <avr/io.h>

// Six HX711 DOUT lines on PD2..PD7 (Arduino D2..D7): one PIND read samples all six at once.
#define HX711_DOUT_PIN_REG PIND
#define HX711_DOUT_DDR DDRD
#define HX711_DOUT_PORT PORTD
#define HX711_DOUT_SHIFT 2          // channel c is bit (c + 2) of PIND
#define HX711_DOUT_MASK 0xFC

// The shared PD_SCK line on PB0 (Arduino D8).
#define HX711_SCK_PORT PORTB
#define HX711_SCK_DDR DDRB
#define HX711_SCK_BIT 0

// The analog backend reads A0..A5 (ADC0..ADC5) against AVcc.
#define ANALOG_FIRST_CHANNEL 0
