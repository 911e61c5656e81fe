"""The board's configuration: pin map, buses, rates, limits (the one place to change them).

Defaults are for an Espressif ESP32-S3-DevKitC-1-N16R8 (the paper's module,
ESP32-S3-WROOM-1-N16R8; its GPIO 19/20 are the native USB and 35-37 the
octal PSRAM, so none of those is used here) wired to the sensors of the
paper's board (Methods, "Fabrication of robot components"): ICM-42688-P on
SPI; BMM350, BMP390L and two INA219 on one I2C bus; two PWM wing servos; the
ELRS receiver on a UART (CRSF, 420000 baud). Pins are GPIO
numbers. Change a value here, redeploy (firmware/README.md); nothing else
in the firmware names a pin.
"""

# --- SPI: ICM-42688-P (SPI mode 0 or 3, <= 24 MHz; FSPI/SPI2 IO-MUX pins of the S3)
IMU_SPI_ID = 2
IMU_SPI_BAUD = 10_000_000
IMU_SCK = 12
IMU_MOSI = 11
IMU_MISO = 13
IMU_CS = 10
IMU_INT1 = 14          # data-ready / FIFO-watermark interrupt (push-pull, active high)

# --- I2C: BMM350 (0x14), BMP390L (0x77, SDO high), INA219 left (0x40) / right (0x41)
I2C_ID = 0
I2C_SDA = 8
I2C_SCL = 9
I2C_FREQ = 400_000
BMM350_ADDR = 0x14
BMP390_ADDR = 0x77
INA219_LEFT_ADDR = 0x40
INA219_RIGHT_ADDR = 0x41
INA219_SHUNT_OHM = 0.1     # the breakout's shunt
INA219_MAX_CURRENT_A = 3.2

# --- servos (index 0 left wing, 1 right wing)
SERVO_LEFT = 4
SERVO_RIGHT = 5
SERVO_FREQ_HZ = 330        # 50..330 Hz (digital servos take 330 Hz)
SERVO_NEUTRAL_US = (1400, 1600)   # stroke angle 0 (the CPG calibration's neutral, docs/protocol.md)
SERVO_US_PER_RAD = 896.0
SERVO_DIRECTION = (1, -1)
PULSE_LIMITS_US = (500, 2500)      # hard limits, whatever the host sends

# --- ELRS receiver (CRSF) on UART1
CRSF_UART_ID = 1
CRSF_TX = 17
CRSF_RX = 18
CRSF_BAUD = 420_000
CRSF_FAILSAFE_MS = 250     # no RC_CHANNELS frame for this long: link down (no override)
OVERRIDE_CHANNEL = 4       # AUX1 (channel 5, 0-based 4): high = the pilot takes over
OVERRIDE_THRESHOLD_US = 1700

# --- host link
LINK = 'usb'               # 'usb' (USB-CDC serial, the S3's native USB) or 'tcp'
TCP_PORT = 5760            # LINK = 'tcp': board_bridge --port tcp://ROBOT:5760
WIFI_SSID = ''
WIFI_PASSWORD = ''

# --- rates [Hz] and timeouts
IMU_RATE_HZ = 100          # 100 (default) .. 1000 (via the FIFO)
MAG_RATE_HZ = 50
BARO_RATE_HZ = 50
POWER_RATE_HZ = 20
RC_RATE_HZ = 20
HEARTBEAT_RATE_HZ = 5
LOOP_REPORT_S = 5          # TEXT with the main loop's own timing every this many seconds
SERVO_TIMEOUT_MS = 100
HOST_TIMEOUT_MS = 500

# --- IMU mounting: rows of the rotation from the sensor axes to the body FLU frame
# (+x forward, +y left, +z up; docs/protocol.md 4). Default: chip x forward, y left, z up.
IMU_ROTATION = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
MAG_ROTATION = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
