(** * The closed loop over QP mode's decision tree (qpsafe.qpmode.QPMode.tick), one row.

    Each tick the code takes one branch for each row (qpsafe/qpmode.py):
    - [BQP]: a safe state (every row accepts qdot = 0, zero_accepted) and the QP's answer accepted by
      the monitor (row_holds, binary64) with the row's clamped perceived distance: path "qp";
    - [BFallback]: a safe state and the fallback's command, the first candidate scale the monitor
      accepts on every row, else the zero command (Fallback.v [fallback]): path "fallback";
    - [BProven]: an unsafe state and a command accepted with the row's true (perceived) d — the
      barrier QP's answer or the proven-row retreat of issue 15 (QPMode._proven_retreat), or a row
      that is not violated in a recovery tick: path "qp" / "recovery";
    - [BWeak]: an unsafe state, the row violated, and recovery's weaker row (row_holds with
      d := m: g.qdot.dt <= -eps): path "recovery";
    - [BStop]: the zero command: path "stop".

    [decision_tree_closed_loop]: with the error budget against the margin alone (Errors.v's named
    errors, the percept error included) the row's element keeps the clearance
    D k - r >= min(D 0 - r, margin - Et/gamma) - W k * Ee, W k the number of the first k ticks that
    took [BWeak] or [BStop] for this row, Ee = E_lin + E_grad + E_track, Et = Ee + gamma Z.
    [decision_tree_never_crosses]: no such tick, clearance >= min(D 0 - r, margin - Et/gamma) >= 0.

    Discharged inside the proof, by existing lemmas: the float monitor ([monitor_row_sound_constants]),
    the fallback's "checked or zero" ([fallback_passes_every_row]), a safe state keeps d >= m
    ([safe_state_keeps_margin], through [zero_command_accepted]), the clamp of d down
    ([row_exact_d_mono]), the dt raise in a safe state ([row_exact_dt_mono]), recovery's weak row
    ([recovery_row_sound]).  Hypotheses left, named: the code's control flow as above (read from
    qpmode.py, tested), its refusal of a raised dt or a clamped-up d in an unsafe state ([recovery_dt],
    [clamp]), and the physical error bounds (linearisation: Curvature.v proves E_lin = K H^2/2;
    gradient, tracking, percept: measured, docs/safety-case.md). *)

From Coq Require Import ZArith Reals Lra Psatz List.
From QPSafe Require Import Constants Monitor Invariance Errors Fallback Safety.
Import ListNotations.
Open Scope R_scope.

Inductive Branch := BQP | BFallback | BProven | BWeak | BStop.

(** The branches that keep the proven row (the row with the row's own d). *)
Definition proven_b (b : Branch) : bool :=
  match b with BQP | BFallback | BProven => true | BWeak | BStop => false end.

(** in_range of a command gives in_range of the zero command of the same length. *)
Lemma in_range_zeros (g q : list R) (dt d m gamma : R) :
  in_range g q dt d m gamma -> in_range g (zeros (length g)) dt d m gamma.
Proof.
  intros (Hlen & Hn & Hg & Hq & Hrest).
  split; [unfold zeros; rewrite repeat_length; reflexivity|].
  split; [exact Hn|]. split; [exact Hg|]. split; [|exact Hrest].
  apply Forall_forall. intros y Hy. unfold zeros in Hy. apply repeat_spec in Hy. subst y.
  rewrite Rabs_R0. unfold qdot_abs_max. lra.
Qed.

(** A perceived argmax costs at most twice the percept error: the face the code picks (largest
    perceived distance) is within 2Z of every face's true distance (keep-out boxes re-choose their
    face on perceived float distances; Invariance.v's [keep_out_invariant] uses the true argmax). *)
Lemma perceived_argmax (dist dhat : R) (dist' dhat' Z : R) :
  Rabs (dhat - dist) <= Z -> Rabs (dhat' - dist') <= Z -> dhat' <= dhat -> dist' <= dist + 2 * Z.
Proof.
  intros H1 H2 H. apply abs_le_inv in H1, H2. lra.
Qed.

(** The decision tree, per tick, as qpmode.py takes it, on one row (coefficients g k, the monitor's
    d dc k, m = margin + r): the one home of the [tick] hypothesis of Loop.v's [DecisionTree],
    Progress.v's [WeakProgress] and [SwitchingTree] and Body.v's [BodyLoop]. *)
Definition code_tick (choice : Z -> bool) (gamma m : R) (g qd : nat -> list R) (dc dtr : nat -> R)
    (br : nat -> Branch) (rows : nat -> list FRow) (xq cands : nat -> list R) (k : nat) : Prop :=
  match br k with
  | BQP => zero_ok choice gamma eps (mkFRow (g k) (dc k) m)
           /\ in_range (g k) (qd k) (dtr k) (dc k) m gamma
           /\ row_accepts choice (g k) (qd k) (dtr k) (dc k) m gamma eps
  | BFallback => In (mkFRow (g k) (dc k) m) (rows k)
           /\ (forall f, In f (rows k) -> zero_ok choice gamma eps f)
           /\ qd k = fallback choice (rows k) (xq k) (dtr k) gamma eps (cands k)
           /\ in_range (g k) (qd k) (dtr k) (dc k) m gamma
  | BProven => in_range (g k) (qd k) (dtr k) (dc k) m gamma
           /\ row_accepts choice (g k) (qd k) (dtr k) (dc k) m gamma eps
  | BWeak => in_range (g k) (qd k) (dtr k) m m gamma
           /\ row_accepts choice (g k) (qd k) (dtr k) m m gamma eps
  | BStop => qd k = zeros (length (g k))
  end.

Section DecisionTree.

Variable choice : Z -> bool.
Variables gamma margin r : R.
Local Notation m := (margin + r).
(** Tick k: the row's coefficients g k, the command qd k, the perceived distance dhat k, the
    distance the monitor reads dc k (clamped), the tick's dt and the rows' dtr (row_dt). *)
Variables (g qd : nat -> list R) (dhat dc dt dtr : nat -> R).
Variables (D Dpred a_true : nat -> R) (E_lin E_grad E_track Z : R).
Variable br : nat -> Branch.
(** The fallback's data on a fallback tick: the tick's rows, the QP's answer, the candidate scales. *)
Variables (rows : nat -> list FRow) (xq : nat -> list R) (cands : nat -> list R).

Hypothesis gamma_pos : 0 < gamma <= 1.
(** Physical (Errors.v's names): *)
Hypothesis linearisation : forall k, Rabs (Dpred k - (D k - a_true k)) <= E_lin.
Hypothesis gradient_error :
  forall k, Rabs (a_true k - dot_ex 0 (combine (g k) (qd k)) * dt k) <= E_grad.
Hypothesis tracking : forall k, Rabs (D (S k) - Dpred k) <= E_track.
Hypothesis percept : forall k, Rabs (dhat k - D k) <= Z.
(** The budget against the margin alone (not margin + r). *)
Hypothesis budget : E_lin + E_grad + E_track + gamma * Z <= gamma * margin.
(** The code (qpsafe.monitor.clamp_distance, row_dt; qpmode's recovery refuses a raised dt and a
    clamped-up d with a stop): *)
Hypothesis dt_rule : forall k, 0 <= dt k <= dtr k.
Hypothesis recovery_dt : forall k, br k = BProven \/ br k = BWeak -> dtr k = dt k.
Hypothesis clamp : forall k, proven_b (br k) = true -> dc k <= dhat k.
(** The decision tree, per tick, as qpmode.py takes it. *)
Hypothesis tick : forall k, code_tick choice gamma m g qd dc dtr br rows xq cands k.

(** a k: the row's exact linear approach this tick. *)
Definition approach (k : nat) : R := dot_ex 0 (combine (g k) (qd k)) * dt k.

(** A safe state's row at the raised dt is the row at the true dt. *)
Lemma safe_row_exact (k : nat) :
  zero_ok choice gamma eps (mkFRow (g k) (dc k) m) ->
  in_range (g k) (qd k) (dtr k) (dc k) m gamma ->
  row_accepts choice (g k) (qd k) (dtr k) (dc k) m gamma eps ->
  row_exact (g k) (qd k) (dt k) (dc k) m gamma.
Proof.
  intros Hz Hr Ha.
  pose proof (safe_state_keeps_margin choice (mkFRow (g k) (dc k) m) (dtr k) gamma
                ltac:(lra) (in_range_zeros _ _ _ _ _ _ Hr) Hz) as Hm. simpl in Hm.
  apply (row_exact_dt_mono (g k) (qd k) (dt k) (dtr k) (dc k) m gamma (dt_rule k)).
  - right. apply Rmult_le_pos; lra.
  - exact (monitor_row_sound_constants choice _ _ _ _ _ _ Hr Ha).
Qed.

(** Every proven branch keeps the exact row with the perceived d. *)
Lemma proven_branch_row (k : nat) :
  proven_b (br k) = true -> approach k <= gamma * (dhat k - m).
Proof.
  intros Hb. pose proof (tick k) as T. unfold code_tick in T. pose proof (clamp k Hb) as Hc.
  assert (Hex : row_exact (g k) (qd k) (dt k) (dc k) m gamma).
  { destruct (br k) eqn:E; simpl in Hb; try discriminate.
    - destruct T as (Hz & Hr & Ha). exact (safe_row_exact k Hz Hr Ha).
    - destruct T as (Hin & Hsafe & Hq & Hr).
      assert (Ha : row_accepts choice (g k) (qd k) (dtr k) (dc k) m gamma eps).
      { rewrite Hq.
        exact (fallback_passes_every_row choice (rows k) (xq k) (dtr k) gamma eps (cands k) Hsafe _ Hin). }
      exact (safe_row_exact k (Hsafe _ Hin) Hr Ha).
    - destruct T as (Hr & Ha). rewrite <- (recovery_dt k (or_introl E)).
      exact (monitor_row_sound_constants choice _ _ _ _ _ _ Hr Ha). }
  apply (row_exact_d_mono (g k) (qd k) (dt k) (dhat k) (dc k) m gamma ltac:(lra) Hc) in Hex.
  exact Hex.
Qed.

(** Recovery's weak row and the stop never approach, to first order. *)
Lemma weak_branch_row (k : nat) : proven_b (br k) = false -> approach k <= 0.
Proof.
  intros Hb. pose proof (tick k) as T. unfold code_tick in T. unfold approach.
  destruct (br k) eqn:E; simpl in Hb; try discriminate.
  - destruct T as (Hr & Ha). rewrite <- (recovery_dt k (or_intror E)).
    exact (recovery_row_sound choice _ _ _ _ _ Hr Ha).
  - rewrite T, dot_ex_zeros. lra.
Qed.

(** W k: how many of the ticks 0 .. k-1 took a weak branch (recovery's weaker row or the stop). *)
Fixpoint weak_count (k : nat) : R :=
  match k with O => 0 | S j => weak_count j + (if proven_b (br j) then 0 else 1) end.

Lemma weak_count_nonneg (k : nat) : 0 <= weak_count k.
Proof. induction k as [|k IH]; simpl; [lra|]. destruct (proven_b (br k)); lra. Qed.

Local Notation Ee := (E_lin + E_grad + E_track).
Local Notation Et := (E_lin + E_grad + E_track + gamma * Z).
Definition loop_floor : R := margin - Et / gamma.

Lemma loop_floor_nonneg : 0 <= loop_floor.
Proof.
  unfold loop_floor. assert (Et / gamma <= margin).
  { apply Rmult_le_reg_l with gamma; [lra|]. replace (gamma * (Et / gamma)) with Et by (field; lra). lra. }
  lra.
Qed.

(** One tick: the clearance c = D - r obeys c' = c - a + e with |e| <= Ee. *)
Lemma one_tick (k : nat) :
  Rabs ((D (S k) - r) - ((D k - r) - approach k)) <= Ee.
Proof.
  pose proof (linearisation k) as H1. pose proof (gradient_error k) as H2. pose proof (tracking k) as H3.
  unfold approach. apply abs_le_inv in H1, H2, H3. apply abs_le. split; lra.
Qed.

Theorem decision_tree_closed_loop : r <= D O -> forall k,
  Rmin (D O - r) loop_floor - weak_count k * Ee <= D k - r.
Proof.
  intros H0 k. pose proof loop_floor_nonneg as HL.
  assert (HEe : 0 <= Ee).
  { pose proof (linearisation O) as H1. pose proof (gradient_error O) as H2. pose proof (tracking O) as H3.
    pose proof (Rabs_pos (Dpred O - (D O - a_true O))). pose proof (Rabs_pos (D 1%nat - Dpred O)).
    pose proof (Rabs_pos (a_true O - dot_ex 0 (combine (g O) (qd O)) * dt O)). lra. }
  induction k as [|k IH].
  - simpl. pose proof (Rmin_l (D O - r) loop_floor). lra.
  - simpl. set (B := Rmin (D O - r) loop_floor - weak_count k * Ee) in *.
    assert (HB : B <= loop_floor).
    { unfold B. pose proof (Rmin_r (D O - r) loop_floor). pose proof (weak_count_nonneg k). nra. }
    assert (HBdef : B = Rmin (D O - r) loop_floor - weak_count k * Ee) by reflexivity.
    pose proof (one_tick k) as T. apply abs_le_inv in T.
    destruct (proven_b (br k)) eqn:Hb; cbv beta iota.
    + (* the proven row: c' - L >= (1 - gamma)(c - L) >= (1 - gamma)(B - L) >= B - L *)
      pose proof (proven_branch_row k Hb) as Hrow.
      pose proof (percept k) as Hp. apply abs_le_inv in Hp.
      assert (Hg : gamma * (dhat k - D k) <= gamma * Z) by (apply Rmult_le_compat_l; lra).
      assert (HLg : gamma * loop_floor = gamma * margin - Et) by (unfold loop_floor; field; lra).
      assert (Step : D (S k) - r - loop_floor >= (1 - gamma) * (D k - r - loop_floor)) by nra.
      assert ((1 - gamma) * (D k - r - loop_floor) >= (1 - gamma) * (B - loop_floor)) by nra.
      assert ((1 - gamma) * (B - loop_floor) >= B - loop_floor) by nra.
      replace ((weak_count k + 0) * Ee) with (weak_count k * Ee) by ring. lra.
    + pose proof (weak_branch_row k Hb).
      replace ((weak_count k + 1) * Ee) with (weak_count k * Ee + Ee) by ring. lra.
Qed.

(** No weak tick for this row: the clearance never falls below min(c_0, margin - Et/gamma) >= 0. *)
Corollary decision_tree_never_crosses :
  r <= D O -> (forall k, proven_b (br k) = true) -> forall k,
  0 <= Rmin (D O - r) loop_floor /\ Rmin (D O - r) loop_floor <= D k - r.
Proof.
  intros H0 Hall k. pose proof loop_floor_nonneg as HL.
  split; [apply Rmin_glb; lra|].
  pose proof (decision_tree_closed_loop H0 k) as Hk.
  assert (Hw : weak_count k = 0).
  { clear Hk. induction k as [|k IH]; simpl; [reflexivity|]. rewrite (Hall k). lra. }
  rewrite Hw in Hk. lra.
Qed.

End DecisionTree.

(** ** Face switching on perceived distances (a keep-out box re-choosing its face every tick)

    The code (qpsafe/barriers/keepout.py, capsule.py) picks, each tick, the face of largest
    *perceived* distance and writes the row for it; the element is outside the box while the true
    max-face distance X k = max_f dist f k is positive.  With perceived distances within Z of the
    true ones, the chosen face's true distance is within 2Z of X ([perceived_argmax]); every tick
    keeping the chosen face's proven row then keeps X k - r >= min(X 0 - r, margin - Es/gamma),
    Es = Ee + (2 - gamma) Z: the price of switching on percepts is 2(1 - gamma) Z more budget than a
    fixed face (Loop.v's [decision_tree_never_crosses] has Ee + gamma Z). *)
Section Switching.

Variable Face : Type.
Variables (faces : list Face) (dist dhat : Face -> nat -> R) (c : nat -> Face).
Variables (gamma margin r Z Ee : R) (X a e : nat -> R).
Hypothesis gamma_pos : 0 < gamma <= 1.
(** X k is the true max-face distance: attained by a face, at least every face's. *)
Hypothesis max_attained : forall k, exists f, In f faces /\ X k = dist f k.
Hypothesis max_bound : forall k f, In f faces -> dist f k <= X k.
(** The code's choice: a face of largest perceived distance. *)
Hypothesis chosen_in : forall k, In (c k) faces.
Hypothesis chosen_max : forall k f, In f faces -> dhat f k <= dhat (c k) k.
Hypothesis percept : forall k f, In f faces -> Rabs (dhat f k - dist f k) <= Z.
(** The chosen face's row, its dynamics and error (as in the decision tree's proven branches). *)
Hypothesis dynamics : forall k, dist (c k) (S k) = dist (c k) k - a k + e k.
Hypothesis error : forall k, Rabs (e k) <= Ee.
Hypothesis row : forall k, a k <= gamma * (dhat (c k) k - (margin + r)).
Hypothesis budget : Ee + (2 - gamma) * Z <= gamma * margin.

Definition switch_floor : R := margin - (Ee + (2 - gamma) * Z) / gamma.

Lemma chosen_near_max (k : nat) : X k <= dist (c k) k + 2 * Z.
Proof.
  destruct (max_attained k) as (f & Hf & HX). rewrite HX.
  apply (perceived_argmax (dist (c k) k) (dhat (c k) k) (dist f k) (dhat f k) Z).
  - apply percept, chosen_in.
  - apply percept, Hf.
  - apply chosen_max, Hf.
Qed.

Theorem switching_closed_loop : r <= X O -> forall k,
  0 <= Rmin (X O - r) switch_floor /\ Rmin (X O - r) switch_floor <= X k - r.
Proof.
  intros H0.
  assert (HZ : 0 <= Z).
  { pose proof (percept O (c O) (chosen_in O)). pose proof (Rabs_pos (dhat (c O) O - dist (c O) O)). lra. }
  assert (HL : 0 <= switch_floor).
  { unfold switch_floor. assert ((Ee + (2 - gamma) * Z) / gamma <= margin).
    { apply Rmult_le_reg_l with gamma; [lra|].
      replace (gamma * ((Ee + (2 - gamma) * Z) / gamma)) with (Ee + (2 - gamma) * Z) by (field; lra). lra. }
    lra. }
  assert (HLg : gamma * switch_floor = gamma * margin - (Ee + (2 - gamma) * Z))
    by (unfold switch_floor; field; lra).
  intros k. split; [apply Rmin_glb; lra|].
  induction k as [|k IH]; [apply Rmin_l|].
  set (B := Rmin (X O - r) switch_floor) in *.
  assert (HB : B <= switch_floor) by apply Rmin_r.
  pose proof (max_bound (S k) (c k) (chosen_in k)) as Hnext.
  pose proof (chosen_near_max k) as Hnear.
  pose proof (dynamics k) as Hd. pose proof (row k) as Hr.
  pose proof (error k) as He. apply abs_le_inv in He.
  pose proof (percept k (c k) (chosen_in k)) as Hp. apply abs_le_inv in Hp.
  (* X' - r - L >= (1 - gamma)(X - r - L) >= (1 - gamma)(B - L) >= B - L *)
  assert (Step : X (S k) - r - switch_floor >= (1 - gamma) * (X k - r - switch_floor)).
  { assert (gamma * (dhat (c k) k - dist (c k) k) <= gamma * Z) by (apply Rmult_le_compat_l; lra).
    assert ((1 - gamma) * (X k) <= (1 - gamma) * (dist (c k) k + 2 * Z)) by (apply Rmult_le_compat_l; lra).
    nra. }
  assert ((1 - gamma) * (X k - r - switch_floor) >= (1 - gamma) * (B - switch_floor)) by nra.
  assert ((1 - gamma) * (B - switch_floor) >= B - switch_floor) by nra.
  lra.
Qed.

End Switching.
