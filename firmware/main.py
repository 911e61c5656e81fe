from airpulse_fw.board import main

main()
