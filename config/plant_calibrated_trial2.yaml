source_logs:
- examples/flight_logs/pitch_offset_trial2.csv.gz
channel: offset
gains:
- 0.6
- 0.55
- 0.05
split: 0.6
evaluations: 60
parameters:
  imu_offset_x:
    value: -0.03
    default: 0.0
    bounds:
    - -0.03
    - 0.03
    meaning: 'IMU ahead of the inertia table''s origin [m] (board placement: +-30
      mm)'
  imu_offset_z:
    value: -0.007358113852718704
    default: 0.0
    bounds:
    - -0.03
    - 0.03
    meaning: IMU above the inertia table's origin [m] (+-30 mm)
  hinge_aero_coeff:
    value: 0.00011632316772656025
    default: 0.00012
    bounds:
    - 4.0e-05
    - 0.0003
    meaning: aerodynamic hinge moment k phi'|phi'| of the servo load [N m s^2]
before:
  cost: 22.698753077299656
  trials:
  - log: examples/flight_logs/pitch_offset_trial2.csv.gz
    fit_part:
      interval_s:
      - 0.0
      - 8.045999908447266
      pitch_fit_pct: -6.23730408255867
      pitch_rmse_deg: 7.3240505556514
      accel_mean_g:
      - 1.9950179073093168
      - 1.5927122079078135
      accel_std_g:
      - 0.8975619826517888
      - 0.8046749380609362
      forward_mean_g:
      - -0.08455333019890386
      - 0.3344858611825193
      power_w:
      - 6.017384296233857
      - 5.925472164948454
    held_out:
      interval_s:
      - 8.045999908447266
      - 14.40999984741211
      pitch_fit_pct: 26.633214653264204
      pitch_rmse_deg: 6.44495233489927
      accel_mean_g:
      - 2.0457256844151974
      - 1.5550636404640104
      accel_std_g:
      - 0.873132686790793
      - 0.8845008178336116
      forward_mean_g:
      - -0.11086535280800343
      - 0.2799842767295598
      power_w:
      - 6.150732642265645
      - 5.300719811320754
    whole:
      interval_s:
      - 0.0
      - 14.40999984741211
      pitch_fit_pct: 9.585869121554946
      pitch_rmse_deg: 6.985957679224817
      accel_mean_g:
      - 2.0152858927893704
      - 1.5757783402315344
      accel_std_g:
      - 0.8882255565049594
      - 0.8417255497484323
      forward_mean_g:
      - -0.09507029076450965
      - 0.3099717114568599
      power_w:
      - 6.070683858853573
      - 5.644068130311615
after:
  cost: 6.070664702243555
  trials:
  - log: examples/flight_logs/pitch_offset_trial2.csv.gz
    fit_part:
      interval_s:
      - 0.0
      - 8.045999908447266
      pitch_fit_pct: -6.820849197529388
      pitch_rmse_deg: 7.364280434981051
      accel_mean_g:
      - 1.7192290898796228
      - 1.5927122079078135
      accel_std_g:
      - 0.7761694285823924
      - 0.8046749380609362
      forward_mean_g:
      - 0.17087296477476585
      - 0.3344858611825193
      power_w:
      - 5.924961452435432
      - 5.925472164948454
    held_out:
      interval_s:
      - 8.045999908447266
      - 14.40999984741211
      pitch_fit_pct: 28.126068159458107
      pitch_rmse_deg: 6.313811660751755
      accel_mean_g:
      - 1.7489116550146535
      - 1.5550636404640104
      accel_std_g:
      - 0.7607866896354379
      - 0.8845008178336116
      forward_mean_g:
      - 0.1483363845011144
      - 0.2799842767295598
      power_w:
      - 6.053469618621554
      - 5.300719811320754
    whole:
      interval_s:
      - 0.0
      - 14.40999984741211
      pitch_fit_pct: 9.877250511930702
      pitch_rmse_deg: 6.963443742057015
      accel_mean_g:
      - 1.7310932620737889
      - 1.5757783402315344
      accel_std_g:
      - 0.7701950380782219
      - 0.8417255497484323
      forward_mean_g:
      - 0.16186505498604312
      - 0.3099717114568599
      power_w:
      - 5.976326386869259
      - 5.644068130311615
