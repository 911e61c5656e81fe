source_logs:
- examples/flight_logs/pitch_offset_trial2.csv.gz
channel: offset
gains:
- 0.3779
- 0.28
- 0.0238
integral_limit_deg: 0.836
split: 0.6
evaluations: 40
parameters:
  force_scale:
    value: 0.7236567296394446
    default: 1.0
    bounds:
    - 0.5
    - 1.2
    meaning: 'flapping force over the clamped rig''s profile [-] (free body: the undulating
      fuselage changes the wings'' airflow; 0.5..1.2)'
  hinge_aero_coeff:
    value: 0.00011682169487225915
    default: 0.00012
    bounds:
    - 4.0e-05
    - 0.0003
    meaning: aerodynamic hinge moment k phi'|phi'| of the servo load [N m s^2]
onboard_controller:
  gains:
  - 0.6097
  - 0.4518
  - 0.0383
  stroke_per_command: 0.6198
  replayed_as:
    pitch_kp: 0.3779
    pitch_ki: 0.28
    pitch_kd: 0.0238
    pitch_integral_limit_deg: 0.836
    delta_s_max_deg: 9.297
  integral_limit_deg: 1.349
  bias_deg: -0.199
  rms_deg: 1.092
  command_std_deg: 4.702
  named_gains_fit:
    gains:
    - 0.6
    - 0.55
    - 0.05
    integral_limit_deg: 1.5933561785816768
    bias_deg: -0.07192033403060083
    rms_deg: 1.157525164564181
before:
  cost: 1.9484520246288064
  trials:
  - log: examples/flight_logs/pitch_offset_trial2.csv.gz
    fit_part:
      interval_s:
      - 0.0
      - 8.045999908447266
      pitch_fit_pct: 15.727370841898724
      pitch_rmse_deg: 5.809795360883284
      accel_mean_g:
      - 1.9920225303588985
      - 1.5927122079078135
      accel_std_g:
      - 0.900838082956839
      - 0.8046749380609363
      forward_mean_g:
      - -0.12105614524194634
      - 0.3344858611825193
      power_w:
      - 6.009299192790748
      - 5.925472164948455
      pitch_fit_pct_spread: 0.8224402097718667
      pitch_rmse_deg_spread: 0.05669942142628826
    held_out:
      interval_s:
      - 8.045999908447266
      - 13.40999984841211
      pitch_fit_pct: 34.99155980212844
      pitch_rmse_deg: 5.7107081421289605
      accel_mean_g:
      - 2.0369764159590136
      - 1.61758519681306
      accel_std_g:
      - 0.8847668521970137
      - 0.8460513347502222
      forward_mean_g:
      - -0.16605145932298815
      - 0.3228677839851024
      power_w:
      - 6.132658464103045
      - 5.944282309124767
      pitch_fit_pct_spread: 1.6996351190307297
      pitch_rmse_deg_spread: 0.14930553760948276
    whole:
      interval_s:
      - 0.0
      - 13.40999984841211
      pitch_fit_pct: 25.314823820989172
      pitch_rmse_deg: 5.770640883043703
      accel_mean_g:
      - 2.0099906755353802
      - 1.6028694664949752
      accel_std_g:
      - 0.8947224970854135
      - 0.8219142348808587
      forward_mean_g:
      - -0.13904084945330983
      - 0.3297414448669202
      power_w:
      - 6.058606105112442
      - 5.93316527037319
      pitch_fit_pct_spread: 1.1570588145756469
      pitch_rmse_deg_spread: 0.08940155518241587
    seeds: 3
    identified:
      sim:
        fit_pct: 77.0773043441537
        stable: true
        poles:
        - - -1.2821
          - -3.6471
        - - -1.2821
          - 3.6471
        - - -1.5569
          - 0.0
        dominant_pole: -1.2820785308510585
      real:
        fit_pct: 53.96110237039133
        stable: true
        poles:
        - - -11.6698
          - 0.0
        - - -1.4518
          - -7.4596
        - - -1.4518
          - 7.4596
        dominant_pole: -1.4517910896204977
      dominant_pole_ratio: 0.8831012533533302
after:
  cost: 0.08544548938497451
  trials:
  - log: examples/flight_logs/pitch_offset_trial2.csv.gz
    fit_part:
      interval_s:
      - 0.0
      - 8.045999908447266
      pitch_fit_pct: 14.951494358311189
      pitch_rmse_deg: 5.863284656755478
      accel_mean_g:
      - 1.643927665831579
      - 1.5927122079078135
      accel_std_g:
      - 0.76538838544908
      - 0.8046749380609363
      forward_mean_g:
      - 0.0044966356849300134
      - 0.3344858611825193
      power_w:
      - 5.926535522866527
      - 5.925472164948455
      pitch_fit_pct_spread: 1.5094276421465098
      pitch_rmse_deg_spread: 0.10406066359315404
    held_out:
      interval_s:
      - 8.045999908447266
      - 13.40999984841211
      pitch_fit_pct: 34.46666301952917
      pitch_rmse_deg: 5.756818036798685
      accel_mean_g:
      - 1.6657775170121505
      - 1.61758519681306
      accel_std_g:
      - 0.7684779186845594
      - 0.8460513347502222
      forward_mean_g:
      - -0.02244605865301234
      - 0.3228677839851024
      power_w:
      - 6.0467012676862515
      - 5.944282309124767
      pitch_fit_pct_spread: 2.6001533296008414
      pitch_rmse_deg_spread: 0.22841213763841994
    whole:
      interval_s:
      - 0.0
      - 13.40999984841211
      pitch_fit_pct: 24.658905311355895
      pitch_rmse_deg: 5.821321223658587
      accel_mean_g:
      - 1.6526610888239623
      - 1.6028694664949752
      accel_std_g:
      - 0.7667012830690875
      - 0.8219142348808587
      forward_mean_g:
      - -0.006272405452383262
      - 0.3297414448669202
      power_w:
      - 5.9745659771718005
      - 5.93316527037319
      pitch_fit_pct_spread: 1.9707831134730738
      pitch_rmse_deg_spread: 0.15227495184534443
    seeds: 3
    identified:
      sim:
        fit_pct: 79.29985738333427
        stable: true
        poles:
        - - -1.2808
          - -3.4457
        - - -1.2808
          - 3.4457
        - - -1.7187
          - 0.0
        dominant_pole: -1.2808376015093397
      real:
        fit_pct: 53.96110237039133
        stable: true
        poles:
        - - -11.6698
          - 0.0
        - - -1.4518
          - -7.4596
        - - -1.4518
          - 7.4596
        dominant_pole: -1.4517910896204977
      dominant_pole_ratio: 0.882246495839945
delta_s_max_deg: 9.297
terms:
- accel_mean
- accel_std
- power
